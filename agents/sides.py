"""A learned side selector for the crowd: path-steer with each robot pushed to a side at first.

At the first step of an episode the agent reads, from the crowd env's observation, each
robot's side ``s_i ∈ {−1, 0, +1}`` (+1: to the left of its goal − start direction, −1: to
the right, 0: no push), pushes robot ``i`` with ``magnitude · s_i · l_i`` (``l_i`` the unit
vector 90° to the left of its goal offset at the start, action units) for the first
``hold`` steps, then acts as ``path-steer`` (zero action over path-steer's env).  It runs
no search and no simulation: the side is a small MLP of the robot's own observation block
(``robot_features``), fitted by ``python -m train.sides`` to which held sides rescued
training episodes.  The push is an ordinary action: the env's projection keeps the
certificate, whatever the sides.  A robot whose goal is the antipode of its start (the
swap layouts, which path-steer solves) is never pushed (``swap_robots``).  On the held-out
episodes it does not beat path-steer measurably (docs/crowd.md, "A learned side selector").

The MLP ``(F) → hidden → hidden → 3`` (tanh) gives per robot ``(b_i, w_i, c_i)``: the
success model ``P(success | s, o) = σ(mean_i b_i + Σ_i (s_i w_i − |s_i| c_i))``, whose best
pattern decomposes per robot: ``s_i = sign(w_i)`` where ``|w_i| > c_i``, else 0.  Weights
are a plain JSON file (``load_sides``), read with numpy alone.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .base import PATH_STEER, Agent, mlp_forward

CROWD = "rmp_gym/MultiRobotCrowd-v0"
#: entries of one robot's block of the crowd's centralized observation: position, goal −
#: position, velocity, then the k = 4 nearest others' relative positions and velocities
NUM_NEIGHBOURS = 4
BLOCK = 6 + 4 * NUM_NEIGHBOURS


def robot_blocks(obs: np.ndarray) -> np.ndarray:
    """The robots' blocks ``(B, N, 22)`` of crowd observations ``(B, N·22 + 2)``."""
    obs = np.asarray(obs, dtype=float)
    n = (obs.shape[-1] - 2) // BLOCK
    if obs.ndim != 2 or obs.shape[1] != n * BLOCK + 2 or n < 2:
        raise ValueError(
            f"expected crowd observations (B, N·{BLOCK} + 2) with N ≥ 2, got {obs.shape}"
        )
    return obs[:, :-2].reshape(obs.shape[0], n, BLOCK)


def goal_frames(blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(u, l)`` ``(B, N, 2)`` each: the unit goal offset of each robot and its left normal
    (u rotated by +90°)."""
    offset = blocks[..., 2:4]
    u = offset / np.maximum(np.linalg.norm(offset, axis=-1, keepdims=True), 1e-9)
    return u, np.stack([-u[..., 1], u[..., 0]], axis=-1)


def robot_features(obs: np.ndarray) -> np.ndarray:
    """Each robot's view ``(B, N, 23)`` in its own goal frame (x along goal − position, y to
    its left): its position (the pillars' centre is the origin), goal distance, the frame's
    angle against the pillars' four-fold symmetry (cos 4φ, sin 4φ), its velocity, and the 4
    nearest others' relative positions and velocities."""
    blocks = robot_blocks(obs)
    u, left = goal_frames(blocks)

    def frame(vectors):  # (B, N, j, 2) → (B, N, 2j): components along u and l
        along = (vectors * u[:, :, None]).sum(-1)
        across = (vectors * left[:, :, None]).sum(-1)
        return np.stack([along, across], axis=-1).reshape(*vectors.shape[:2], -1)

    B, N = blocks.shape[:2]
    k = NUM_NEIGHBOURS
    phi = np.arctan2(u[..., 1], u[..., 0])
    parts = [
        frame(blocks[..., None, 0:2]),
        np.linalg.norm(blocks[..., 2:4], axis=-1, keepdims=True),
        np.stack([np.cos(4 * phi), np.sin(4 * phi)], axis=-1),
        frame(blocks[..., None, 4:6]),
        frame(blocks[..., 6 : 6 + 2 * k].reshape(B, N, k, 2)),
        frame(blocks[..., 6 + 2 * k :].reshape(B, N, k, 2)),
    ]
    return np.concatenate(parts, axis=-1)


def swap_robots(obs: np.ndarray) -> np.ndarray:
    """``(B, N)`` bool: the robots whose goal is the antipode of their position (1e-3 task
    units, float32 observations): at t = 0 every robot of the antipodal and symmetric swap
    layouts, which path-steer solves (0 failures in 487 such training episodes), and no robot
    of a derangement (its goal is another robot's noisy start)."""
    blocks = robot_blocks(obs)
    return np.linalg.norm(2 * blocks[..., 0:2] + blocks[..., 2:4], axis=-1) < 1e-3


def held_push(obs: np.ndarray, signs: np.ndarray, magnitude: float) -> np.ndarray:
    """The held action ``(B, 2N)``: robot i pushed by ``magnitude · s_i`` along its left
    normal ``l_i`` (from the observation), for ``signs`` ``(B, N)`` in {−1, 0, +1}."""
    _, left = goal_frames(robot_blocks(obs))
    push = magnitude * np.asarray(signs, dtype=float)[..., None] * left
    return push.reshape(len(push), -1).astype(np.float32)


class SideMLP:
    """The per-robot MLP ``(F) → (b, w, c)`` in numpy: ``layers`` a list of ``(W (out, in),
    bias (out,))``, tanh between them; ``mean``/``std`` ``(F,)`` normalise the features."""

    def __init__(self, layers, mean, std, margin: float = 0.0):
        self.margin = float(margin)
        self.layers = [(np.asarray(W, float), np.asarray(b, float)) for W, b in layers]
        self.mean, self.std = np.asarray(mean, float), np.asarray(std, float)
        if self.layers[0][0].shape[1] != len(self.mean) or self.layers[-1][0].shape[0] != 3:
            raise ValueError("a side MLP maps the features to 3 outputs (b, w, c)")

    def __call__(self, features: np.ndarray) -> np.ndarray:
        """``(..., F)`` → ``(..., 3)``: ``b, w, c`` per robot."""
        return mlp_forward((features - self.mean) / self.std, self.layers)

    def sides(self, obs: np.ndarray) -> np.ndarray:
        """The best pattern ``(B, N)`` in {−1, 0, +1} of the success model for crowd
        observations ``(B, obs_dim)``: ``sign(w_i)`` where ``|w_i| − c_i > margin``, else 0;
        never a push for a swap robot (``swap_robots``)."""
        _, w, c = np.moveaxis(self(robot_features(obs)), -1, 0)
        push = (np.abs(w) - c > self.margin) & ~swap_robots(obs)
        return np.where(push, np.sign(w), 0.0)

    def to_json(self) -> dict:
        return {
            "layers": [[W.tolist(), b.tolist()] for W, b in self.layers],
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "margin": self.margin,
        }


#: the hand-written rules a side-selector agent may record instead of an MLP: one side for
#: every robot of a derangement (+1 left, −1 right), none for a swap robot
RULES = {"left": 1.0, "right": -1.0}


def fixed_sides(rule: str):
    """The selector of a hand-written rule (``RULES``): ``obs (B, D) → signs (B, N)``."""
    if rule not in RULES:
        raise ValueError(f"unknown side rule {rule!r}; the rules are {list(RULES)}")
    side = RULES[rule]

    def selector(obs):
        return np.where(swap_robots(obs), 0.0, side)

    return selector


class SidesAgent(Agent):
    """Path-steer with a held push to a side chosen per robot at the episode's start.

    selector: the side MLP (or any callable ``obs (B, D) → signs (B, N)``); hold: steps the
    push is held (the env's dt is 0.05 s); magnitude: the push's length in action units.  An
    episode starts where the observation's time features read t = 0 (sin = 0, cos = 1, which
    no later step of dt = 0.05 s reaches exactly); the agent counts each slot's steps from
    there, so it follows vector envs' autoresets.
    """

    def __init__(self, selector, hold: int, magnitude: float = 1.0, name: str = "sides"):
        if not (isinstance(hold, int | np.integer) and hold >= 0):
            raise ValueError(f"hold must be an integer number of steps ≥ 0, got {hold!r}")
        if not 0.0 <= magnitude <= 1.0:
            raise ValueError(f"magnitude must lie in [0, 1] (the action box), got {magnitude}")
        self.selector, self.hold, self.magnitude, self.name = selector, int(hold), magnitude, name
        self.env_id, self.env_kwargs = CROWD, dict(PATH_STEER[CROWD], projection=True)
        self.push, self.steps = None, None

    def check_env(self, env) -> None:
        """Only the crowd (any settings: it is path-steer's zero action after the push)."""
        if env.spec is None or env.spec.id != CROWD:
            raise ValueError(
                f"agent {self.name!r} acts in {CROWD}, not {getattr(env.spec, 'id', env)}"
            )

    def bind(self, env) -> None:
        self.push, self.steps = None, None

    def act(self, obs, action_space):
        """The held push of each slot in its first ``hold`` steps, zero after; a slot whose
        observation reads t = 0 gets its pattern from ``selector`` and starts counting."""
        obs = np.asarray(obs)
        B = obs.shape[0]
        if self.push is None or len(self.push) != B:
            self.push = np.zeros((B,) + action_space.shape, dtype=np.float32)
            self.steps = np.full(B, self.hold, dtype=np.int64)
        start = (obs[:, -2] == 0.0) & (obs[:, -1] == 1.0)
        if start.any():
            signs = self.selector(obs[start])
            self.push[start] = held_push(obs[start], signs, self.magnitude)
            self.steps[start] = 0
        action = np.where((self.steps < self.hold)[:, None], self.push, 0.0)
        self.steps += 1
        return action.astype(np.float32).reshape((B,) + action_space.shape)


def load_sides(path, name: str = "sides") -> SidesAgent:
    """The agent written by ``python -m train.sides`` (a folder with ``agent.json``): its
    side MLP or, for ``--rule``, the hand-written rule it records."""
    record = json.loads((Path(path) / "agent.json").read_text())
    if record.get("kind") != "sides":
        raise ValueError(f"{path} holds no side-selector agent (agent.json kind is not 'sides')")
    if "rule" in record:
        selector = fixed_sides(record["rule"])
    else:
        selector = SideMLP(**record["mlp"]).sides
    return SidesAgent(selector, record["hold"], record["magnitude"], name=name)


def is_sides(path) -> bool:
    """Whether the agent folder ``path`` holds a side-selector agent."""
    record = Path(path) / "agent.json"
    return record.exists() and json.loads(record.read_text()).get("kind") == "sides"
