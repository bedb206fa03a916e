"""The Robotarium profile: the testbed's robots, limits and checks, and the exported controller.

Numpy only (importing it imports neither gymnasium nor torch nor SB3), so that a controller
trained here runs on the Robotarium:

- ``kinematics``: the testbed's constants, the look-ahead map and its inverse, wheel limits,
  forward Euler;
- ``checks``: the testbed's acceptance checks (outside the arena, colliders too close,
  actuator limit);
- ``dynamics``: the profile behind ``dynamics="robotarium"`` in the formation and
  multi-robot environments;
- ``barrier``: the testbed's own safety filter (the unicycle barrier certificate, solved as
  the testbed solves it), a baseline;
- ``policy``: a learned policy exported to numpy (``agents.export`` writes it);
- ``controller``: Robotarium poses ``(3, N)`` to wheel-safe commands ``(2, N)``;
- ``testbed``: a stand-in for the testbed's simulator class (start-up drive included), to run
  testbed scripts here;
- ``simulator``: the Robotarium's own simulator where it is installed, else the stand-in;
- ``acceptance``: the controllers on the simulator, run after run;
- ``script``: one self-contained script to upload (``agents.export --robotarium``).

docs/theory.md §3.4 has the constants and maps, docs/design.md §3.7 the profile's contract,
docs/testbed.md what was checked against which simulator.
"""

from .barrier import UniBarrierCertificate
from .checks import CHECKS
from .controller import RobotariumController, build_task
from .dynamics import ROBOTARIUM_INFO_KEYS, RobotariumDynamics, velocity_command
from .kinematics import RobotariumParams
from .policy import MlpPolicy
from .testbed import Robotarium

__all__ = [
    "CHECKS",
    "MlpPolicy",
    "ROBOTARIUM_INFO_KEYS",
    "Robotarium",
    "RobotariumController",
    "RobotariumDynamics",
    "RobotariumParams",
    "UniBarrierCertificate",
    "build_task",
    "velocity_command",
]
