"""Recipe 3 (docs/extending.md): a new task and its environment, registered in one call.

A point robot reaches a goal with the toy ``SoftWell`` leaf (recipe 1) as its goal geometry,
a CLF leaf over it taking the policy's action, and a damper.  Register it with

    import toy_env, gymnasium as gym
    toy_env.register()
    env = gym.make("toy/SoftWellReaching-v0")
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from toy_leaf import SoftWell

from rmp_gym.envs import RMPEnv, RMPVectorEnv, TaskCore
from rmp_gym.envs.scene import Scene
from rmp_gym.registry import EnvRecord, register_env
from rmp_gym.rmp import ClfLeaf, Damper, Node, Offset
from rmp_gym.tasks import ControlParams, Task


@dataclass(frozen=True)
class SoftWellTaskParams:
    control: ControlParams = field(default_factory=ControlParams)
    arena: float = 3.0  # starts and goals in [−arena, arena]²
    success_radius: float = 0.1


class SoftWellTask(Task):
    """One planar robot, a goal leaf over ``SoftWell`` and a damper."""

    num_robots = num_goals = 1

    def __init__(self, batch=1, params=None, **kwargs):
        self.params = params or SoftWellTaskParams()
        super().__init__(batch, **kwargs)

    def build_tree(self):
        c = self.params.control
        root = Node()
        goal = ClfLeaf(
            SoftWell(),
            nominal=self.nominal,
            action_scale=c.action_scale,
            v_ref=c.v_ref,
            projection=self.projection,
        )
        root.add(Offset(self.goal_view()), goal)
        root.add(Offset(np.zeros(2)), Damper(name="damper"))
        return root

    def default_goal(self):
        return np.zeros((1, 2))

    def clearance(self, q):
        return np.full(q.shape[0], np.inf)  # nothing to hit

    def success(self, q, qd):
        return np.linalg.norm(q - self.goal[:, 0], axis=1) <= self.params.success_radius

    def goal_error(self, q):
        return q[:, None, :] - self.goal

    def sample(self, rng, n):
        a = self.params.arena
        start, goal = rng.uniform(-a, a, (n, 2)), rng.uniform(-a, a, (n, 1, 2))
        return start, np.zeros((n, 2)), goal


class SoftWellCore(TaskCore):
    task_class, params_class = SoftWellTask, SoftWellTaskParams

    def observation_bounds(self):
        return np.full(4, -np.inf), np.full(4, np.inf)

    def observe(self, index=None):
        index = slice(None) if index is None else index
        to_goal = self.task.goal[index][:, 0] - self.q[index]
        return np.concatenate([to_goal, self.qd[index]], axis=1).astype(np.float32)

    def scene(self, i):
        a = self.params.arena + 0.5
        return Scene(
            limits=((-a, a), (-a, a)), robot_radius=0.1, goal_robots=(0,), title="SoftWellReaching"
        )


class SoftWellEnv(RMPEnv):
    """Reach a goal through the toy leaf; action ``(2,)``, observation ``(4,)``."""

    core_class = SoftWellCore


class SoftWellVectorEnv(RMPVectorEnv):
    core_class = SoftWellCore


RECORD = EnvRecord(
    id="toy/SoftWellReaching-v0",
    env="toy_env:SoftWellEnv",
    vector_env="toy_env:SoftWellVectorEnv",
    max_episode_steps=200,
)


def register():
    """The one registration call: Gymnasium and the project's registry."""
    return register_env(RECORD)
