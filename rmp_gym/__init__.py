"""rmp_gym: provably stable, learnable multi-objective robot control.

``rmp_gym.rmp`` (the RMPflow / RMPflow-CLF core) and ``rmp_gym.sim`` (the simulator) need numpy
alone.  When gymnasium is installed, importing ``rmp_gym`` registers every environment of
``rmp_gym.registry.ENVS`` (string entry points: nothing heavy is imported until an
environment is made).
"""

from .registry import ENVS, EnvRecord, register_env

for _record in list(ENVS.values()):
    register_env(_record)

__all__ = ["ENVS", "EnvRecord", "register_env"]
