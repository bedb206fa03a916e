"""RMPflow-CLF's formation on the Robotarium: a script in the testbed's own style.

On the Robotarium (or with its public simulator installed) ``rps.robotarium`` provides the
``Robotarium`` class; elsewhere the stand-in ``rmp_gym.robotarium.testbed`` does, with the
same API, dynamics and acceptance checks.  The script needs numpy and the ``rmp_gym``
package next to it (``rmp_gym.robotarium`` imports numpy alone).

    python docs/examples/robotarium_formation.py [--policy formation.npz] [--legs 3]

``--policy``: a learned leader policy exported by ``python -m agents.export`` (default: the
spiral nominal, RMPflow-CLF's own controller).  The leader shuttles between the two goals,
which are swapped each time it arrives; the script prints the arrivals and the testbed's
error counts.
"""

from __future__ import annotations

import argparse

import numpy as np

try:
    from rps import robotarium
except ImportError:  # not on the testbed: the stand-in
    from rmp_gym.robotarium import testbed as robotarium

from rmp_gym.robotarium import RobotariumController
from rmp_gym.robotarium.controller import FORMATION_ID, formation_start


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default=None, help="an exported policy (.npz)")
    ap.add_argument("--legs", type=int, default=3, help="goals to reach")
    ap.add_argument("--iterations", type=int, default=3000, help="most steps (0.033 s each)")
    args = ap.parse_args(argv)
    if args.policy:
        controller = RobotariumController.load(args.policy)
    else:
        controller = RobotariumController.from_config(FORMATION_ID, {"nominal": "spiral"})
    goals, N = controller.task.params.goals, controller.num_robots
    controller.set_goals(goals[0])
    poses, _ = formation_start(controller.task)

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
    return arrivals, r.debug()


if __name__ == "__main__":
    main()
