"""A held route selector for the cluttered preset: one route choice per episode, from its start.

The route action (``action_frame="route"``, docs/cluttered.md "The route action") picks the
path field that the steering heuristic follows and a turn off it; the zero action is
``path-steer``.  This agent looks at the first observation of each episode, scores every
choice of a small catalogue (``choices``: the path field ``a0`` held for the whole episode,
the turn ``a1`` for its first ``hold`` control periods) with a small MLP, and holds the
choice of best score, keeping path-steer (choice 0) unless another scores better by more
than ``margin``.  The MLP's scores are, by its ``output``, either each choice's predicted
chance of a certified success (``"success"``: one sigmoid per choice) or the probabilities
of a softmax policy over the choices fitted to maximise its expected certified success
(``"policy"``; ``train.route_select``).  It acts from its observations alone: no search and
no simulation at run time.

A saved agent is a folder with one ``agent.json`` (``kind: "route-select"``): the env
keyword arguments, the width of the observations it was fitted on, the catalogue, the
feature normalisation, the MLP's weights and output (plain numbers, loaded without pickle)
and the training record (``python -m train.route_select``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .base import PATH_STEER, Agent, mlp_forward

ENV_ID = "rmp_gym/ClutteredGoalReaching2D-v0"
#: the env this agent acts in: path-steer's, with the route action and every route field
#: observed (the default clearances 0.2, 0.3, 0.5 m)
ENV_KWARGS = {**PATH_STEER[ENV_ID], "action_frame": "route", "path_observation": True}
#: how many route fields the observation shows, and the cap (m) on an observed path length
#: (a field with no way to the goal observes a very large length)
FIELDS, LENGTH_CAP = 3, 30.0
#: a fresh episode's observed phase ``(sin(t/4), cos(t/4))`` is exactly ``(0, 1)``; within
#: 60 s no later control period comes within 3e-3 of it (t/4 is never a multiple of 2π)
FRESH_TOL = 1e-6
KIND = "route-select"
#: what the MLP's outputs are: each choice's chance of success (a sigmoid each) or the
#: logits of a softmax policy over the choices
OUTPUTS = ("success", "policy")


def observation_layout(obs_dim: int) -> dict:
    """Where the entries the features read sit in an observation of ``obs_dim`` entries of
    ``ENV_KWARGS``'s env (``12 + 3k + 3·FIELDS``, k nearest obstacles): ``goal`` (the goal
    offset), ``velocity``, ``surface`` (the k surface distances), ``walls``, ``phase`` and
    ``fields`` (start of the per-field (length, direction) triples)."""
    k, rest = divmod(obs_dim - 12 - 3 * FIELDS, 3)
    if rest or k < 1:
        raise ValueError(f"an observation of {obs_dim} entries is not the route env's")
    return {
        "goal": slice(2, 4),
        "velocity": slice(4, 6),
        "surface": slice(8, 6 + 3 * k, 3),
        "walls": slice(6 + 3 * k, 10 + 3 * k),
        "phase": slice(10 + 3 * k, 12 + 3 * k),
        "fields": 12 + 3 * k,
    }


def features(obs: np.ndarray) -> np.ndarray:
    """Layout features ``(B, 16)`` of observations ``(B, obs_dim)`` (m, unitless), invariant
    under turns of the arena: each field's path length (capped at ``LENGTH_CAP``) less the
    straight distance ``d``, the differences of the fields' lengths, ``d``, the cosines
    between the fields' directions and of each with the goal's direction, the side (sine) of
    the default field's direction against the goal's, the speed, the start velocity's
    component along the default field's direction, the nearest surface and wall."""
    obs = np.asarray(obs, dtype=float)
    lay = observation_layout(obs.shape[1])
    f0 = lay["fields"]
    length = np.minimum(obs[:, f0 : f0 + 3 * FIELDS : 3], LENGTH_CAP)
    dirs = np.stack([obs[:, f0 + 3 * j + 1 : f0 + 3 * j + 3] for j in range(FIELDS)], axis=1)
    goal = obs[:, lay["goal"]]
    d = np.linalg.norm(goal, axis=1)
    g = goal / np.maximum(d, 1e-9)[:, None]
    v = obs[:, lay["velocity"]]
    mid = dirs[:, FIELDS // 2]
    cols = [
        *(length - d[:, None]).T,
        length[:, 1] - length[:, 0],
        length[:, 2] - length[:, 1],
        d,
        np.einsum("bi,bi->b", dirs[:, 0], mid),
        np.einsum("bi,bi->b", dirs[:, 2], mid),
        *np.einsum("bji,bi->jb", dirs, g),
        mid[:, 0] * g[:, 1] - mid[:, 1] * g[:, 0],
        np.linalg.norm(v, axis=1),
        np.einsum("bi,bi->b", v, mid),
    ]
    near = np.min(obs[:, lay["surface"]], axis=1)
    wall = np.min(obs[:, lay["walls"]], axis=1)
    return np.stack([*cols, near, wall], axis=1)


def held_actions(choices: np.ndarray, steps) -> np.ndarray:
    """The route actions ``(B, 2)`` of choices ``(B, 3)`` after ``steps`` control periods (an
    int or ``(B,)``): the field ``a0`` always, the turn ``a1`` while ``steps < hold``."""
    choices = np.asarray(choices, dtype=float)
    turn = np.where(np.asarray(steps) < choices[:, 2], choices[:, 1], 0.0)
    return np.stack([choices[:, 0], turn], axis=1).astype(np.float32)


def choose(p: np.ndarray, margin: float) -> np.ndarray:
    """The choice ``(B,)`` for scores ``p`` ``(B, C)`` (predicted success probabilities, or
    a policy's probabilities): the highest, if it beats choice 0's (path-steer) by more than
    ``margin``, else 0."""
    best = np.argmax(p, axis=1)
    gain = p[np.arange(len(p)), best] - p[:, 0]
    return np.where(gain > margin, best, 0)


class RouteSelectAgent(Agent):
    """Hold, from each episode's first observation, the catalogue choice of best score
    (module docstring).

    choices: ``(C, 3)`` rows ``(a0, a1, hold)`` (the route action; the field is held for the
    whole episode, the turn for ``hold`` control periods; row 0 is path-steer, ``(0, 0, 0)``);
    mean, std: ``(F,)`` feature normalisation; layers: the MLP (``mlp_forward``); margin: how much
    higher another choice's score must be than path-steer's; obs_dim: the width of the
    observations it was fitted on (another width, e.g. another team size or number of
    observed obstacles, is refused: it was never trained there); output: one of ``OUTPUTS``,
    what the MLP's outputs mean.
    """

    #: the saved agent's ``kind``, the env it acts in and that env's keywords
    kind, env_id, default_kwargs = KIND, ENV_ID, ENV_KWARGS
    features = staticmethod(features)

    def __init__(
        self,
        choices,
        mean,
        std,
        layers,
        margin: float,
        obs_dim: int,
        output: str,
        name=None,
        record=None,
    ):
        self.choices = np.asarray(choices, dtype=float).reshape(-1, 3)
        if self.choices.shape[0] < 1 or np.any(self.choices[0] != 0.0):
            raise ValueError(f"choice 0 must be path-steer (0, 0, 0), got {self.choices[:1]}")
        self.mean, self.std = np.asarray(mean, float), np.asarray(std, float)
        self.layers = [(np.asarray(w, float), np.asarray(b, float)) for w, b in layers]
        if not self.mean.shape == self.std.shape == (self.layers[0][0].shape[1],):
            raise ValueError(
                f"the MLP reads {self.layers[0][0].shape[1]} features, the normalisation has "
                f"{self.mean.shape} and {self.std.shape}"
            )
        if self.layers[-1][0].shape[0] != len(self.choices):
            raise ValueError(
                f"the MLP scores {self.layers[-1][0].shape[0]} choices, the catalogue has "
                f"{len(self.choices)}"
            )
        self.margin, self.name, self.record = float(margin), name or self.kind, record or {}
        self.obs_dim = int(obs_dim)
        if output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}, got {output!r}")
        self.output = output
        self.env_kwargs = dict(self.default_kwargs)
        self.choice = np.zeros(0, dtype=int)  # per slot: the held choice
        self.steps = np.zeros(0, dtype=int)  # per slot: control periods since its choice

    def probabilities(self, obs: np.ndarray) -> np.ndarray:
        """The scores ``(B, C)`` of the choices at first observations ``(B, obs_dim)``:
        each one's predicted certified-success probability (``output="success"``) or the
        policy's probability of it (``"policy"``)."""
        x = (self.features(obs) - self.mean) / self.std
        z = mlp_forward(x, self.layers)
        if self.output == "success":
            return 1.0 / (1.0 + np.exp(-z))
        z = np.exp(z - z.max(axis=1, keepdims=True))
        return z / z.sum(axis=1, keepdims=True)

    def select(self, obs: np.ndarray) -> np.ndarray:
        """The choice ``(B,)`` (an index into ``choices``) for first observations ``obs``:
        the highest scored, if it beats path-steer's score by more than ``margin``, else
        0."""
        return choose(self.probabilities(obs), self.margin)

    @staticmethod
    def phase(obs: np.ndarray) -> np.ndarray:
        """The observed phase ``(sin(t/4), cos(t/4))`` ``(B, 2)`` of observations ``obs``."""
        return obs[:, observation_layout(obs.shape[1])["phase"]]

    @staticmethod
    def actions(obs: np.ndarray, rows: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """The actions ``(B, A)`` of the held choices ``rows`` ``(B, 3)`` after ``steps``
        ``(B,)`` control periods, at observations ``obs``: ``held_actions``."""
        return held_actions(rows, steps)

    def begin(self, obs: np.ndarray, fresh: np.ndarray) -> None:
        """Note what the held actions need from the first observations of the slots
        ``fresh`` ``(B,)`` bool (``obs`` the whole batch's); nothing for the route
        action."""

    def act(self, obs, action_space):
        obs = np.asarray(obs)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(
                f"{self.kind} was fitted on observations (B, {self.obs_dim}), got {obs.shape}"
            )
        fresh = np.all(np.abs(self.phase(obs) - [0.0, 1.0]) < FRESH_TOL, axis=1)
        resize = len(self.choice) != len(obs)
        if resize and not fresh.all():
            raise ValueError(
                f"{self.kind} must see each episode from its first observation (t = 0): "
                f"a batch of {len(obs)} came with {int((~fresh).sum())} episodes under way"
            )
        # selected (and so checked) before any state changes
        chosen = self.select(obs[fresh]) if fresh.any() else None
        if resize:
            self.choice, self.steps = np.zeros(len(obs), int), np.zeros(len(obs), int)
        if fresh.any():
            self.choice[fresh] = chosen
            self.steps[fresh] = 0
            self.begin(obs, fresh)
        action = self.actions(obs, self.choices[self.choice], self.steps)
        self.steps += 1
        return action

    def check_env(self, env) -> None:
        """Refuse (``ValueError``) an env other than ``env_id`` with ``default_kwargs``, or
        one whose observations are not ``obs_dim`` wide."""
        spec, want = env.spec, self.default_kwargs
        if spec is None or spec.id != self.env_id:
            raise ValueError(
                f"{self.kind} acts in {self.env_id} only, not {getattr(spec, 'id', None)}"
            )
        kwargs = {k: spec.kwargs.get(k) for k in want}
        if kwargs != want:
            raise ValueError(f"{self.kind} needs the env keywords {want}, got {kwargs}")
        width = env.single_observation_space.shape
        if width != (self.obs_dim,):
            raise ValueError(
                f"{self.kind} was fitted on observations of {self.obs_dim} entries, the env's "
                f"have {width} (another team size or number of observed obstacles?)"
            )

    @classmethod
    def from_json(cls, data: dict, name: str | None = None):
        """The agent stored as ``data`` (``to_json``); ``ValueError`` for another kind."""
        if data.get("kind") != cls.kind:
            raise ValueError(f"not a {cls.kind} agent (kind {data.get('kind')!r})")
        missing = {"choices", "mean", "std", "layers", "margin", "obs_dim", "output"} - set(data)
        if missing:
            raise ValueError(f"a {cls.kind} agent without {sorted(missing)}")
        return cls(
            data["choices"],
            data["mean"],
            data["std"],
            data["layers"],
            data["margin"],
            data["obs_dim"],
            data["output"],
            name=name,
            record=data.get("record"),
        )

    @classmethod
    def load(cls, path, name: str | None = None):
        """The agent of this class saved in folder ``path`` (``save``); ``ValueError``
        naming the file for another kind or a malformed record."""
        data = json.loads((Path(path) / "agent.json").read_text())
        try:
            return cls.from_json(data, name)
        except ValueError as err:
            raise ValueError(f"{path}/agent.json: {err}") from None

    @classmethod
    def is_saved(cls, path) -> bool:
        """Whether the agent folder ``path`` holds an agent of this class."""
        record = Path(path) / "agent.json"
        return record.exists() and json.loads(record.read_text()).get("kind") == cls.kind

    def to_json(self) -> dict:
        """The agent as ``agent.json`` stores it."""
        return {
            "kind": self.kind,
            "env": self.env_id,
            "env_kwargs": dict(self.default_kwargs),
            "choices": self.choices.tolist(),
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "layers": [[w.tolist(), b.tolist()] for w, b in self.layers],
            "margin": self.margin,
            "obs_dim": self.obs_dim,
            "output": self.output,
            "record": self.record,
        }

    def save(self, folder) -> Path:
        """Write ``folder/agent.json``; returns the folder."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "agent.json").write_text(json.dumps(self.to_json(), indent=1))
        return folder


def is_route_select(path) -> bool:
    """Whether the agent folder ``path`` holds a route-select agent."""
    return RouteSelectAgent.is_saved(path)


def load_route_select(path, name: str | None = None) -> RouteSelectAgent:
    """The route-select agent saved in folder ``path`` (``RouteSelectAgent.save``)."""
    return RouteSelectAgent.load(path, name)
