"""One file to upload: a self-contained testbed script and its parameters.

``write_script(folder, name, config, policy)`` writes ``folder/name.py`` and
``folder/name.npz``.  The script is in the testbed's own form (``Robotarium(...)``, then
``get_poses`` → controller → ``set_velocities`` → ``step``, then the simulator's end call)
and needs numpy alone besides the simulator: it carries, compressed inside it, the modules of
``rmp_gym`` that the controller imports (the profile, the tree, the task; none of them
imports anything but numpy) and loads them from a temporary file at start.  The ``.npz``
holds the controller's configuration (environment id and keyword arguments, the run's legs
and step budget) and, for a learned policy, its weights (``MlpPolicy``'s format).
``python -m agents.export --robotarium DIR`` writes them (docs/testbed.md).
"""

from __future__ import annotations

import base64
import io
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np

#: The modules the script needs (with every module they import in turn).
ENTRY_MODULES = (
    "rmp_gym.robotarium.acceptance",
    "rmp_gym.robotarium.controller",
    "rmp_gym.robotarium.simulator",
    "rmp_gym.robotarium.testbed",
)

TEMPLATE = '''"""{title}

Exported from rmp_gym by ``python -m agents.export --robotarium``: a Robotarium script that
needs numpy alone (and the simulator).  Its parameters are in {npz} beside it; the rmp_gym
modules it runs are packed below ({count} modules).
"""

import base64
import json
import os
import sys
import tempfile

import numpy as np

BUNDLE = (
{bundle}
)


def load_bundle():
    """Put the packed modules on the import path (a zip in a temporary file)."""
    handle, path = tempfile.mkstemp(suffix=".zip")
    with os.fdopen(handle, "wb") as f:
        f.write(base64.b64decode("".join(BUNDLE)))
    sys.path.insert(0, path)


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    params = os.path.join(here, {npz!r})
    load_bundle()
    from rmp_gym.robotarium.acceptance import start_poses
    from rmp_gym.robotarium.controller import RobotariumController
    from rmp_gym.robotarium.simulator import finish, load_simulator

    with np.load(params, allow_pickle=False) as f:
        config = json.loads(str(f["script"]))
        learned = "weight_0" in f
    if learned:
        controller = RobotariumController.load(params)
    else:
        controller = RobotariumController.from_config(config["env_id"], config["env_kwargs"])
    task, N = controller.task, controller.num_robots
    shuttle = task.num_goals == 1
    goals = task.params.goals if shuttle else [task.default_goal()]
    controller.set_goals(goals[0])
    poses = start_poses(controller)
    robotarium = load_simulator()
    r = robotarium.Robotarium(
        number_of_robots=N,
        show_figure=config["show_figure"],
        initial_conditions=poses,
        sim_in_real_time=config["real_time"],
    )
    arrivals = []
    for k in range(config["iterations"]):
        x = r.get_poses()
        if controller.arrived(x):
            arrivals.append(round(k * controller.params.dt, 3))
            if not shuttle or len(arrivals) == config["legs"]:
                break
            controller.set_goals(goals[len(arrivals) % 2])
        dxu = controller(x)
        r.set_velocities(np.arange(N), dxu)
        r.step()
    print("arrivals (s):", arrivals)
    finish(r)


if __name__ == "__main__":
    main()
'''


def bundle_modules(entries=ENTRY_MODULES) -> dict[str, str]:
    """``{path inside the zip: source}`` of the ``rmp_gym`` modules that ``entries`` import
    (found by importing them in a fresh interpreter), the package ``__init__`` files
    included."""
    probe = (
        "import importlib, json, sys\n"
        f"for name in {list(entries)!r}: importlib.import_module(name)\n"
        "print(json.dumps({n: m.__file__ for n, m in sys.modules.items()"
        " if n.split('.')[0] == 'rmp_gym' and getattr(m, '__file__', None)}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    ).stdout
    files = {}
    for name, file in json.loads(out.strip().splitlines()[-1]).items():
        path = Path(file)
        inner = name.replace(".", "/") + ("/__init__.py" if path.name == "__init__.py" else ".py")
        files[inner] = path.read_text()
    return files


def packed(files: dict[str, str]) -> str:
    """The files as a deflated zip, base64 text."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as z:
        for inner in sorted(files):
            z.writestr(inner, files[inner])
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def write_script(folder, name: str, config: dict, policy=None) -> tuple[Path, Path]:
    """Write ``folder/name.py`` and ``folder/name.npz``: the testbed script and its
    parameters.  config: ``env_id``, ``env_kwargs``, ``legs`` (the formation's goals to
    reach), ``iterations`` (most steps), ``show_figure``, ``real_time`` (the simulator's
    options: on for the testbed, off for a quick check); policy: an ``MlpPolicy`` or ``None`` (the
    nominal alone).  Returns both paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    keys = ("env_id", "env_kwargs", "legs", "iterations", "show_figure", "real_time")
    config = {k: config[k] for k in keys}
    json.dumps(config)  # plain JSON only
    arrays = {"script": np.array(json.dumps(config))}
    if policy is not None:
        buffer = io.BytesIO()
        policy.save(buffer)
        buffer.seek(0)
        with np.load(buffer, allow_pickle=False) as f:
            arrays.update({k: f[k] for k in f.files})
    npz = folder / f"{name}.npz"
    np.savez(npz, **arrays)
    files = bundle_modules()
    text = packed(files)
    lines = "\n".join(f'    "{text[i : i + 96]}"' for i in range(0, len(text), 96))
    title = f"{config['env_id']} on the Robotarium" + (
        ", a learned policy" if policy is not None else f", {config['env_kwargs']}"
    )
    script = folder / f"{name}.py"
    script.write_text(TEMPLATE.format(title=title, npz=npz.name, count=len(files), bundle=lines))
    return script, npz
