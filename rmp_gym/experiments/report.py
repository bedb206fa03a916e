"""Markdown tables and console summaries of the experiments' results.

``write_markdown(path, results, out_dir)`` rewrites, for each experiment in ``results``, the
section of ``path`` between ``<!-- BEGIN GENERATED: name -->`` and
``<!-- END GENERATED: name -->`` (figures, metric table, speed and step-control table), and
leaves the hand-written text around them alone; a missing file or section is appended.
"""

from __future__ import annotations

import os
import platform
import re
from pathlib import Path

import numpy as np

COMMAND = (
    "python -m rmp_gym.experiments all --out docs/figures/experiments "
    "--markdown docs/experiments.md"
)


def _fmt(value, spec: str = ".3g") -> str:
    if value is None:
        return "—"
    if isinstance(value, list | tuple):
        return ", ".join(_fmt(v, spec) for v in value)
    if isinstance(value, str):
        return value
    return format(value, spec)


def _table(rows: list[dict], columns: list[tuple]) -> list[str]:
    """``columns``: ``(header, key or function of the row, format spec)``."""
    lines = [
        "| " + " | ".join(c[0] for c in columns) + " |",
        "|" + "|".join("---" for _ in columns) + "|",
    ]
    for row in rows:
        cells = []
        for _, key, spec in columns:
            value = key(row) if callable(key) else row.get(key)
            cells.append(_fmt(value, spec))
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _substeps(r):
    return f"{r['total_substeps']} / {r['steps']} ({r['subdivided_steps']} split)"


COMMON = [
    ("time to goal (s)", "time_to_goal", ".2f"),
    ("path length", "path_length", ".3g"),
    ("min clearance", "min_clearance", ".3g"),
    ("max ΔV per step", "max_v_increase", ".2e"),
    ("jerk RMS", "jerk_rms", ".3g"),
    ("substeps / steps", _substeps, ""),
    ("depth-limit hits", "depth_limit_hits", "d"),
]
RUN_COLUMNS = {
    "goal_reaching_2d": [
        ("controller", "controller", ""),
        (
            "start / velocity",
            lambda r: f"({_fmt(r['start'], 'g')}) / ({_fmt(r['start_velocity'], 'g')})",
            "",
        ),
        *COMMON,
    ],
    "multi_robot": [
        ("controller", "controller", ""),
        ("start", "start", ""),
        *COMMON[:4],
        ("closest to centre", "min_centre_distance", ".3g"),
        ("time within r=3 (s/robot)", "time_within_centre_radius", ".3g"),
        (
            "speed within r=3 mean / min",
            lambda r: (
                f"{_fmt(r['speed_within_centre_radius_mean'])} / "
                f"{_fmt(r['speed_within_centre_radius_min'])}"
            ),
            "",
        ),
        ("stall time (s)", "stall_time", ".3g"),
        *COMMON[4:],
    ],
    "formation": [
        ("controller", "controller", ""),
        ("arrivals (s)", "arrival_times", ".2f"),
        *COMMON[1:4],
        ("formation error max (mm)", lambda r: 1e3 * r["formation_error_max"], ".3f"),
        ("formation error RMS (mm)", lambda r: 1e3 * r["formation_error_rms"], ".3f"),
        ("leader peak speed (m/s)", "leader_peak_speed", ".3f"),
        *COMMON[4:],
    ],
}
#: The formation's runs under the Robotarium profile (``result["robotarium"]["runs"]``).
ROBOTARIUM_COLUMNS = [
    ("controller", "controller", ""),
    ("arrivals (s)", "arrival_times", ".2f"),
    ("formation error max (mm)", lambda r: 1e3 * r["formation_error_max"], ".2f"),
    ("formation error RMS (mm)", lambda r: 1e3 * r["formation_error_rms"], ".2f"),
    ("leader peak speed (m/s)", "leader_peak_speed", ".3f"),
    ("path length", "path_length", ".3g"),
    (
        "V rises (executed / virtual)",
        lambda r: f"{r['v_violations']} / {r['virtual_v_violations']}",
        "",
    ),
    ("max ΔV per step", "max_v_increase", ".2e"),
    ("speed cap bound (robot-steps)", lambda r: f"{100 * r['speed_cap_rate']:.2f} %", ""),
    ("wheel limit bound (robot-steps)", lambda r: f"{100 * r['wheel_cap_rate']:.2f} %", ""),
    ("steps with a cap bound", lambda r: f"{100 * r['capped_step_rate']:.1f} %", ""),
    (
        "outside arena / too close / actuator",
        lambda r: f"{r['outside_arena']} / {r['too_close']} / {r['actuator_limit']}",
        "",
    ),
    ("min collider distance (m)", "min_collider_distance", ".3f"),
    ("max wheel speed (rad/s)", "max_wheel_speed", ".3f"),
]
PERF_COLUMNS = [
    ("rollout", "name", ""),
    ("batch", "batch", "d"),
    ("steps", "steps", "d"),
    ("simulated s", "simulated_seconds", ".1f"),
    ("wall s", "wall_seconds", ".2f"),
    ("simulated s per wall s", "simulated_seconds_per_wall_second", ".0f"),
    ("instance-s per wall s", "instance_seconds_per_wall_second", ".0f"),
    ("ms per step", "wall_ms_per_step", ".2f"),
    ("steps subdivided", lambda r: f"{100 * r['fraction_subdivided']:.2f} %", ""),
    ("mean substeps", "mean_substeps", ".4f"),
    ("max substeps", "max_substeps", "d"),
    ("depth-limit hits", "depth_limit_hits", "d"),
]
TITLES = {
    "goal_reaching_2d": "2D goal reaching (paper Fig. 2)",
    "multi_robot": "Multi-robot goal reaching (paper Fig. 3)",
    "formation": "Formation preservation (paper Fig. 4)",
}


def section(name: str, result: dict, fig_dir: str) -> list[str]:
    """The generated markdown of one experiment; ``fig_dir`` relative to the document."""
    lines = [f"### {TITLES.get(name, name)}: generated results", ""]
    if result.get("quick"):
        lines += ["*(quick mode: shortened runs)*", ""]
    for fig in result["figures"]:
        stem = fig.rsplit(".", 1)[0]
        lines.append(f"![{stem}]({fig_dir}/{fig})")
    lines += ["", f"Metrics ([`{name}.json`]({fig_dir}/{name}.json)):", ""]
    rows = [dict(r, name=k) for k, r in result["runs"].items()]
    lines += _table(rows, [("run", "name", "")] + RUN_COLUMNS[name])
    if "robotarium" in result:
        rows = [dict(r, name=k) for k, r in result["robotarium"]["runs"].items()]
        lines += [
            "",
            'Under the Robotarium profile (`dynamics="robotarium"`; V rises counted against the '
            "executed motion and in the virtual step; the testbed's counts as it counts them):",
            "",
        ]
        lines += _table(rows, [("run", "name", "")] + ROBOTARIUM_COLUMNS)
    perf = result["performance"]
    rows = [dict(g, name=k) for k, g in perf["groups"].items()]
    total = perf["total"]
    lines += [
        "",
        "Simulation speed and step control (zero action; `substeps` counts RK4 "
        "substeps, a step is *subdivided* when step control split it):",
        "",
    ]
    lines += _table(rows, PERF_COLUMNS)
    lines += [
        "",
        f"Total: {total['instance_steps']} instance-steps, "
        f"{total['instance_seconds']:.0f} simulated instance-seconds in "
        f"{total['wall_seconds']:.2f} s of simulation wall time "
        f"({_fmt(total['instance_seconds_per_wall_second'], '.0f')} per wall "
        f"second); {100 * total['fraction_subdivided']:.3f} % of steps subdivided, "
        f"at most {total['max_substeps']} substeps in a step, "
        f"{total['depth_limit_hits']} depth-limit hits. Experiment wall time "
        f"including figures: {_fmt(result.get('wall_seconds'), '.1f')} s.",
        "",
    ]
    return lines


def machine_line() -> str:
    return (
        f"Measured on {platform.machine()} with {os.cpu_count()} CPU cores, Python "
        f"{platform.python_version()}, numpy {np.__version__}."
    )


def summary_section(results: dict) -> list[str]:
    """One row per experiment: speed and step-control totals."""
    rows = []
    for name, result in results.items():
        total = result["performance"]["total"]
        rows.append(dict(total, name=TITLES.get(name, name), wall=result.get("wall_seconds")))
    columns = [
        ("experiment", "name", ""),
        ("rollouts", "rollouts", "d"),
        ("instance-steps", "instance_steps", "d"),
        ("simulated instance-s", "instance_seconds", ".0f"),
        ("simulation wall s", "wall_seconds", ".2f"),
        ("simulated s per wall s", "instance_seconds_per_wall_second", ".0f"),
        ("steps subdivided", lambda r: f"{100 * r['fraction_subdivided']:.3f} %", ""),
        ("mean substeps", "mean_substeps", ".5f"),
        ("max substeps", "max_substeps", "d"),
        ("depth-limit hits", "depth_limit_hits", "d"),
        ("experiment wall s (with figures)", "wall", ".1f"),
    ]
    quick = " (quick mode)" if any(r.get("quick") for r in results.values()) else ""
    wall = sum(r.get("wall_seconds") or 0.0 for r in results.values())
    return (
        ["### Simulation speed and step control: summary" + quick, ""]
        + _table(rows, columns)
        + ["", f"All experiments together: {wall:.1f} s wall time.", ""]
    )


def _replace_block(text: str, name: str, body: str) -> str:
    begin, end = f"<!-- BEGIN GENERATED: {name} -->", f"<!-- END GENERATED: {name} -->"
    block = f"{begin}\n<!-- regenerate with: {COMMAND} -->\n\n{body}\n\n{end}"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        return pattern.sub(lambda _: block, text)
    return text.rstrip("\n") + "\n\n" + block + "\n"


def write_markdown(path, results: dict, out_dir) -> None:
    """Rewrite the generated sections of ``path`` for every experiment in ``results`` (and
    the ``summary`` section when ``results`` holds every experiment)."""
    from . import EXPERIMENTS

    path = Path(path)
    fig_dir = Path(os.path.relpath(Path(out_dir).resolve(), path.parent.resolve())).as_posix()
    text = path.read_text() if path.exists() else "# Experiments\n\n"
    if set(EXPERIMENTS) <= set(results):
        text = _replace_block(
            text, "summary", "\n".join(summary_section(results) + [machine_line()])
        )
    for name, result in results.items():
        body = "\n".join(section(name, result, fig_dir) + [machine_line()])
        text = _replace_block(text, name, body)
    path.write_text(text)


def summary_lines(results: dict) -> list[str]:
    """One line per run: time to goal and the safety numbers (for the console)."""
    lines = []
    for name, result in results.items():
        lines.append(f"== {name} ({_fmt(result.get('wall_seconds'), '.1f')} s wall)")
        for key, r in result["runs"].items():
            extra = ""
            if "formation_error_max" in r:
                extra = f"  formation error max {1e3 * r['formation_error_max']:.3f} mm"
            if "min_centre_distance" in r:
                extra = (
                    f"  closest to centre {r['min_centre_distance']:.2f}"
                    f"  stall {r['stall_time']:.1f} s"
                )
            lines.append(
                f"  {key:28s} goal {_fmt(r['time_to_goal'], '.2f'):>7s} s"
                f"  clearance {r['min_clearance']:.3g}  max dV {r['max_v_increase']:.1e}"
                f"  jerk {r['jerk_rms']:.3g}  substeps {r['total_substeps']}/{r['steps']}"
                f"{extra}"
            )
        total = result["performance"]["total"]
        lines.append(
            f"  speed: {_fmt(total['instance_seconds_per_wall_second'], '.0f')} "
            f"simulated s per wall s, {100 * total['fraction_subdivided']:.3f} % "
            f"of steps subdivided"
        )
    return lines
