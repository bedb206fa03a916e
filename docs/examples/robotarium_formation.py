"""RMPflow-CLF's formation on the Robotarium: a script in the testbed's own style.

With the Robotarium's simulator installed (``rps``: version 1 from the registry, or
version 2) its ``Robotarium`` class runs the script; where ``rps`` is not installed at all
the stand-in ``rmp_gym.robotarium.testbed`` does, with the same API, dynamics, start-up
drive and acceptance checks.  An ``rps`` that is installed but does not import (cvxopt
missing, say) is an error that names what is missing.  The script needs numpy and the
``rmp_gym`` package next to it (``rmp_gym.robotarium`` imports numpy alone).

    python docs/examples/robotarium_formation.py [--policy formation.npz] [--legs 3]
        [--simulator auto|rps|stand-in]

``--policy``: a learned leader policy exported by ``python -m agents.export`` (default: the
spiral nominal, RMPflow-CLF's own controller).  The leader shuttles between the two goals,
which are swapped each time it arrives; the script prints the arrivals and ends with the
simulator's own report (version 2's ``debug()``, version 1's ``call_at_scripts_end()``).
"""

from __future__ import annotations

import argparse

import numpy as np

from rmp_gym.robotarium import RobotariumController
from rmp_gym.robotarium.controller import FORMATION_ID, formation_start
from rmp_gym.robotarium.simulator import error_counts, finish, load_simulator


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default=None, help="an exported policy (.npz)")
    ap.add_argument("--legs", type=int, default=3, help="goals to reach")
    ap.add_argument("--iterations", type=int, default=4000, help="most steps (0.033 s each)")
    ap.add_argument(
        "--simulator", default="auto", choices=("auto", "rps", "stand-in"), help="which to run"
    )
    args = ap.parse_args(argv)
    if args.policy:
        controller = RobotariumController.load(args.policy)
    else:
        controller = RobotariumController.from_config(FORMATION_ID, {"nominal": "spiral"})
    goals, N = controller.task.params.goals, controller.num_robots
    controller.set_goals(goals[0])
    poses, _ = formation_start(controller.task)

    robotarium = load_simulator(args.simulator)
    r = robotarium.Robotarium(
        number_of_robots=N, show_figure=False, initial_conditions=poses.T, sim_in_real_time=False
    )
    arrivals = []
    for k in range(args.iterations):
        x = r.get_poses()
        if controller.arrived(x):
            arrivals.append(round(k * controller.params.dt, 3))
            if len(arrivals) == args.legs:
                break
            controller.set_goals(goals[len(arrivals) % 2])
        dxu = controller(x)
        r.set_velocities(np.arange(N), dxu)
        r.step()
    print(f"arrivals (s): {arrivals}")
    finish(r)
    return arrivals, error_counts(r)


if __name__ == "__main__":
    main()
