"""The worker of ``benchmarks.commit_ab``: one team env of the checkout on ``PYTHONPATH``.

Argument: JSON ``{"params": MultiRobotParams keywords, "batch": B}``.  Prints one JSON line
``{"origin": the rmp_gym package's folder}`` once the env is built and reset (seed 0); then,
for each line ``N`` on stdin, steps the env N times with the actions drawn at start (seed 1,
uniform in the action box) and prints ``{"seconds": wall time, "digest": hash of the
state q, q̇ (float64) and the observations}``.  Uses only what every version of the env has
had (``make_vec`` with ``vectorization_mode="vector_entry_point"``, ``params=``, the native
vector env's ``core``), so that it runs on old checkouts.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time

import gymnasium as gym
import numpy as np

import rmp_gym
from rmp_gym.tasks import MultiRobotParams


def main() -> None:
    spec = json.loads(sys.argv[1])
    batch = spec["batch"]
    env = gym.make_vec(
        "rmp_gym/MultiRobotGoalReaching-v0",
        num_envs=batch,
        vectorization_mode="vector_entry_point",
        params=MultiRobotParams(**spec["params"]),
    )
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(1)
    low, high = env.action_space.low, env.action_space.high
    actions = [rng.uniform(low, high).astype(env.action_space.dtype) for _ in range(16)]
    print(json.dumps({"origin": rmp_gym.__path__[0]}), flush=True)
    for line in sys.stdin:
        steps = int(line)
        t0 = time.perf_counter()
        for k in range(steps):
            obs, *_ = env.step(actions[k % len(actions)])
        seconds = time.perf_counter() - t0
        core = env.unwrapped.core  # the state in float64 (the observations are float32)
        state = (core.q, core.qd, obs)
        digest = hashlib.sha256(b"".join(np.ascontiguousarray(a).tobytes() for a in state))
        print(json.dumps({"seconds": seconds, "digest": digest.hexdigest()}), flush=True)


if __name__ == "__main__":
    main()
