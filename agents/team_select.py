"""A held team choice for the crowd preset: one choice per episode, from its start.

The crowd's ``path-steer`` (``agents.PATH_STEER``) steers each robot around the pillars with
its own rule; this agent adds, over it, one of a small catalogue of team-level choices
``(k, s, hold)`` held for the whole episode (``team_actions``):

- a *pull* ``clip(k · (u − (u·v̂) v̂))`` on every robot at every step, ``u`` the unit
  direction of its goal offset, ``v̂`` of its velocity (zero at rest, where the pull is the
  whole ``k · u``): the part of the straight way to the goal across the robot's motion,
  which the CLF leaves free (``k < 0`` weakens path-steer's own steering, ``k > 0``
  strengthens it);
- a *push* ``s · l_i`` for the first ``hold`` steps on each robot of a derangement
  (``l_i`` the unit left normal of its goal offset at the start; a swap robot is never
  pushed, ``agents.sides.swap_robots``).

The choice comes from a small MLP over rotation-invariant features of the team's start
(``team_features``) that predicts each choice's chance of a certified success, fitted to
full-feedback rollouts by ``python -m train.team_select``; the agent keeps path-steer
(choice 0, ``(0, 0, 0)``) unless another choice is predicted better by more than a margin
(``agents.route_select.RouteSelectAgent``, whose selection and saving it shares).  No search,
no simulation at run time; the actions are ordinary actions, so the projection keeps the
certificate whatever the choice.
"""

from __future__ import annotations

import numpy as np

from .base import PATH_STEER
from .route_select import RouteSelectAgent
from .sides import CROWD, goal_frames, robot_blocks, swap_robots

KIND = "team-select"
#: the pillars' reach from the centre (task units): a pillar centre's offset 1.6 plus its
#: radius 0.8 plus a robot's radius 0.5; a straight way that passes the centre closer meets
#: the pillars
PILLAR_REACH = 1.6 + 0.8 + 0.5


def team_features(obs: np.ndarray) -> np.ndarray:
    """Features ``(B, 13)`` of the team's start in crowd observations ``(B, obs_dim)``,
    unchanged when the ring is turned: whether the layout is a swap (every robot's goal its
    antipode), the mean, least and largest goal distance, the least and mean distance of the
    robots' straight ways from the pillars' centre, how many of those ways meet the pillars,
    the mean sine and absolute sine of the angle from start to goal about the centre, the
    share of robots going round counter-clockwise less clockwise, the mean signed offset of
    the ways, the mean speed (0 at the env's own starts) and the number of robots in
    two-robot exchanges."""
    b = robot_blocks(obs)
    p, offset, v = b[..., 0:2], b[..., 2:4], b[..., 4:6]
    g = p + offset
    d = np.linalg.norm(offset, axis=-1)
    u, _ = goal_frames(b)
    cross = p[..., 0] * u[..., 1] - p[..., 1] * u[..., 0]  # signed offset of the way
    along = -np.einsum("bni,bni->bn", p, u)  # where the way passes closest to the centre
    meets = (along > 0) & (along < d) & (np.abs(cross) < PILLAR_REACH)
    turn = np.arctan2(p[..., 0] * g[..., 1] - p[..., 1] * g[..., 0], np.einsum("bni,bni->bn", p, g))
    n = p.shape[1]
    nearest = np.linalg.norm(g[:, :, None] - p[:, None], axis=-1).argmin(axis=2)
    exchange = nearest[np.arange(len(p))[:, None], nearest] == np.arange(n)
    return np.stack(
        [
            swap_robots(obs).all(axis=1),
            d.mean(axis=1),
            d.min(axis=1),
            d.max(axis=1),
            np.abs(cross).min(axis=1),
            np.abs(cross).mean(axis=1),
            meets.sum(axis=1),
            np.sin(turn).mean(axis=1),
            np.abs(np.sin(turn)).mean(axis=1),
            np.sign(np.round(turn, 3)).sum(axis=1) / n,
            cross.mean(axis=1),
            np.linalg.norm(v, axis=-1).mean(axis=1),
            exchange.sum(axis=1),
        ],
        axis=1,
    ).astype(float)


def team_actions(obs: np.ndarray, rows: np.ndarray, steps, push_dirs: np.ndarray) -> np.ndarray:
    """The actions ``(B, 2N)`` of choices ``rows`` ``(B, 3)`` (``(k, s, hold)``) after
    ``steps`` (an int or ``(B,)``) control periods at crowd observations ``obs``: the pull
    of ``k`` (module docstring) plus, while ``steps < hold``, ``s`` times ``push_dirs``
    ``(B, N, 2)`` (each robot's push direction, zero for a swap robot), clipped to the
    action box [−1, 1]."""
    rows = np.asarray(rows, dtype=float)
    b = robot_blocks(obs)
    u, _ = goal_frames(b)
    v = b[..., 4:6]
    vh = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)
    across = u - np.einsum("bni,bni->bn", u, vh)[..., None] * vh
    pull = np.clip(rows[:, 0, None, None] * across, -1.0, 1.0)
    held = (np.asarray(steps) < rows[:, 2]) * rows[:, 1]
    action = pull + held[:, None, None] * push_dirs
    return np.clip(action, -1.0, 1.0).reshape(len(rows), -1).astype(np.float32)


def push_directions(obs: np.ndarray) -> np.ndarray:
    """Each robot's push direction ``(B, N, 2)`` at the start ``obs``: its unit left normal,
    zero for a swap robot."""
    _, left = goal_frames(robot_blocks(obs))
    return left * ~swap_robots(obs)[..., None]


class TeamSelectAgent(RouteSelectAgent):
    """Hold, from each episode's first observation, the team choice of best predicted
    certified success (module docstring); choices ``(C, 3)`` rows ``(k, s, hold)``, row 0
    path-steer ``(0, 0, 0)``; the rest as ``RouteSelectAgent``."""

    kind, env_id, default_kwargs = KIND, CROWD, PATH_STEER[CROWD]
    features = staticmethod(team_features)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.push = np.zeros((0, 0, 2))  # per slot: each robot's push direction

    @staticmethod
    def phase(obs: np.ndarray) -> np.ndarray:
        """The observed phase ``(B, 2)``: the crowd observation's last two entries."""
        return obs[:, -2:]

    def begin(self, obs: np.ndarray, fresh: np.ndarray) -> None:
        """Keep each fresh slot's push directions (``push_directions``)."""
        shape = (len(obs), robot_blocks(obs).shape[1], 2)
        if self.push.shape != shape:
            self.push = np.zeros(shape)
        self.push[fresh] = push_directions(obs[fresh])

    def actions(self, obs, rows, steps):
        """``team_actions`` with the slots' push directions."""
        return team_actions(obs, rows, steps, self.push)


def is_team_select(path) -> bool:
    """Whether the agent folder ``path`` holds a team-select agent."""
    return TeamSelectAgent.is_saved(path)


def load_team_select(path, name: str | None = None) -> TeamSelectAgent:
    """The team-select agent saved in folder ``path`` (``TeamSelectAgent.save``)."""
    return TeamSelectAgent.load(path, name)
