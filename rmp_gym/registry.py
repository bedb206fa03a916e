"""One record per environment id: the single place where an environment is declared.

Gymnasium registration (``rmp_gym/__init__.py``), the default time limit of the vector envs,
the table of shipped agents (``agents``), the study's and the demo's lists (``train``) and the
tests' parametrization are all read from ``ENVS``.  Adding an environment means writing its
task module (``rmp_gym/tasks``), its env module (``rmp_gym/envs``) and one ``EnvRecord``
here (or, outside this package, one call of ``register_env``); see docs/extending.md.

This module is pure data: importing it imports neither gymnasium nor the environments.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

#: the training variants a record's ``pretrained`` may name (agents of the projected env)
PRETRAINED_VARIANTS = ("projected", "decentralized")


@dataclass(frozen=True)
class EnvRecord:
    """Everything the project needs to know about one environment id.

    id: the Gymnasium id (``"rmp_gym/Name-v0"``); env, vector_env: entry points
    ``"module:Class"`` of the single ``gymnasium.Env`` and the native ``VectorEnv``;
    max_episode_steps: the time limit in control periods (applied by ``gymnasium.make`` to the
    single env and by the vector env itself); kwargs: default keyword arguments, registered
    with the id; config: the PPO training config, a file name in ``train/configs`` (``None``:
    no training); agent: the folder of the shipped agent in ``agents/pretrained`` (its
    unprojected twin is ``agent + "_unfiltered"``; ``None``: none shipped); pretrained: the
    training variant whose shipped agent the controller name ``pretrained`` means, the best
    agent the project has for this env (docs/results.md, "Paired comparisons"): ``"projected"``
    (the study's projected run, the folder ``agent``) or ``"decentralized"`` (one policy shared by
    the robots, ``agent + "_decentralized"``); demo: the
    controllers that the demo (``python -m train.demo``) compares on this env; test_kwargs:
    keyword arguments that make the env small for the test suite (e.g. fewer robots);
    eval_episodes: the held-out episodes per controller in the study.
    """

    id: str
    env: str
    vector_env: str
    max_episode_steps: int
    kwargs: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    config: str | None = None
    agent: str | None = None
    pretrained: str = "projected"
    demo: tuple[str, ...] = ()
    test_kwargs: MappingProxyType = field(default_factory=lambda: MappingProxyType({}))
    eval_episodes: int = 50

    def __post_init__(self):
        if not (isinstance(self.max_episode_steps, int) and self.max_episode_steps > 0):
            raise ValueError(f"{self.id}: max_episode_steps must be a positive int")
        for name in ("env", "vector_env"):
            if ":" not in getattr(self, name):
                raise ValueError(f"{self.id}: {name} must be an entry point 'module:Class'")
        object.__setattr__(self, "kwargs", MappingProxyType(dict(self.kwargs)))
        object.__setattr__(self, "test_kwargs", MappingProxyType(dict(self.test_kwargs)))
        object.__setattr__(self, "demo", tuple(self.demo))
        if self.pretrained not in PRETRAINED_VARIANTS:
            raise ValueError(
                f"{self.id}: pretrained must be one of {PRETRAINED_VARIANTS}, "
                f"got {self.pretrained!r}"
            )

    @property
    def name(self) -> str:
        """The id without namespace and version, e.g. ``"GoalReaching2D"``."""
        return self.id.split("/")[-1].rsplit("-v", 1)[0]


ENVS: dict[str, EnvRecord] = {}


def register_env(record: EnvRecord) -> EnvRecord:
    """Add ``record`` to ``ENVS`` and, if gymnasium is installed, register it there too.

    Registering the same record again is a no-op; another record under a known id raises
    ``ValueError``.
    """
    known = ENVS.get(record.id)
    if known is not None and known != record:
        raise ValueError(f"environment id {record.id!r} is already registered differently")
    ENVS[record.id] = record
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # the numpy-only core: no Gymnasium, nothing to register with
        return record
    if record.id not in registry:
        register(
            id=record.id,
            entry_point=record.env,
            vector_entry_point=record.vector_env,
            max_episode_steps=record.max_episode_steps,
            kwargs=dict(record.kwargs),
        )
    return record


def record_of_class(cls: type, kwargs=None) -> EnvRecord | None:
    """The record whose single or vector entry point names ``cls`` and whose registered
    keyword arguments all appear in ``kwargs`` (the most such arguments wins; several ids may
    share a class, e.g. a preset), or ``None``."""
    path = f"{cls.__module__}:{cls.__qualname__}"
    kwargs = kwargs or {}
    best = None
    for record in ENVS.values():
        if path not in (record.env, record.vector_env):
            continue
        if any(k not in kwargs or kwargs[k] != v for k, v in record.kwargs.items()):
            continue
        if best is None or len(record.kwargs) > len(best.kwargs):
            best = record
    return best


for _record in (
    EnvRecord(
        id="rmp_gym/GoalReaching2D-v0",
        env="rmp_gym.envs.goal_reaching_2d:GoalReaching2DEnv",
        vector_env="rmp_gym.envs.goal_reaching_2d:GoalReaching2DVectorEnv",
        max_episode_steps=800,  # 40 s at dt = 0.05
        config="goal_reaching_2d.toml",
        agent="goal_reaching_2d",
        demo=(
            "pretrained",
            "gds",
            "potential",
            "spiral",
            "random",
            "ppo-residual",
            "ppo-lagrangian",
            "cbf-filter",
            "ppo-unfiltered",
            "qp-clf",
            "qp-clf-slack",
        ),
    ),
    EnvRecord(
        id="rmp_gym/MultiRobotGoalReaching-v0",
        env="rmp_gym.envs.multi_robot:MultiRobotGoalReachingEnv",
        vector_env="rmp_gym.envs.multi_robot:MultiRobotGoalReachingVectorEnv",
        max_episode_steps=2000,  # 100 s at dt = 0.05: enough for RMPflow-GDS to untangle
        config="multi_robot.toml",
        agent="multi_robot",
        # the decentralized agent is faster than the sinusoidal nominal, the centralized one
        # slower (docs/results.md, "Paired comparisons")
        pretrained="decentralized",
        demo=("pretrained", "gds", "spiral", "ppo-unfiltered", "qp-clf-slack"),
        test_kwargs={"num_robots": 3},
    ),
    EnvRecord(
        id="rmp_gym/MultiRobotCrowd-v0",
        env="rmp_gym.envs.multi_robot:MultiRobotGoalReachingEnv",
        vector_env="rmp_gym.envs.multi_robot:MultiRobotGoalReachingVectorEnv",
        max_episode_steps=1200,  # 60 s at dt = 0.05 (docs/crowd.md)
        kwargs={"preset": "crowd"},
        config="crowd_decentralized.toml",  # one policy shared by the robots (train.marl)
        agent="crowd",
        demo=("pretrained", "path-steer", "gds", "spiral"),
        test_kwargs={"num_robots": 4},
        eval_episodes=300,
    ),
    EnvRecord(
        id="rmp_gym/FormationPreservation-v0",
        env="rmp_gym.envs.formation:FormationPreservationEnv",
        vector_env="rmp_gym.envs.formation:FormationPreservationVectorEnv",
        max_episode_steps=1200,  # about 40 s at dt = 0.033
        config="formation.toml",
        agent="formation",
        demo=("pretrained", "gds", "spiral", "ppo-unfiltered"),
    ),
    EnvRecord(
        id="rmp_gym/ClutteredGoalReaching2D-v0",
        env="rmp_gym.envs.cluttered:ClutteredGoalReaching2DEnv",
        vector_env="rmp_gym.envs.cluttered:ClutteredGoalReaching2DVectorEnv",
        max_episode_steps=1200,  # 60 s at dt = 0.05 (docs/cluttered.md: failures are traps)
        config="cluttered.toml",
        agent="cluttered",
        demo=("pretrained", "path-steer", "gds", "potential", "spiral", "random"),
        test_kwargs={"num_obstacles": 3},
        # every variant, the unsafe baselines included; 300 episodes, so that a 10-point gap
        # stands out of the intervals
        eval_episodes=300,
    ),
):
    ENVS[_record.id] = _record
