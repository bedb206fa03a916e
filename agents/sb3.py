"""Trained SB3 agents: a model plus its VecNormalize statistics and its run record.

A saved agent is a folder with ``model.zip`` (SB3), ``vecnormalize.pkl`` (observation
statistics, SB3's ``VecNormalize``) and ``agent.json``: the algorithm (``"algo"``, an SB3
class by its lower-case name), the environment (``"env_spec"``: Gymnasium's
``env.spec.to_json()`` of the single env it was trained on, id and keyword arguments
included), the training seed and config.  Loading a model file unpickles parts of it and can
run arbitrary code: load only agents you trust (the shipped ones in ``agents/pretrained/``
are produced by ``python -m train.ppo``).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.envs.registration import EnvSpec

from rmp_gym.registry import ENVS

from .base import Agent

PRETRAINED = Path(__file__).parent / "pretrained"
#: SB3's algorithms, by the name ``agent.json`` records.
ALGORITHMS = ("a2c", "ddpg", "dqn", "ppo", "sac", "td3")
#: Keyword arguments that say how an env is run, not what it is: never a mismatch.
RUN_KWARGS = (
    "num_envs",
    "vectorization_mode",
    "autoreset_mode",
    "max_episode_steps",
    "render_mode",
    # the robots' dynamics: the policy acts on the same virtual double integrator and
    # observations either way (the Robotarium profile executes its commands on unicycles)
    "dynamics",
)


def pretrained_path(env_id: str, variant: str | None = None) -> Path:
    """Folder of the shipped agent of a training variant (``train.ppo.VARIANTS``, or
    ``"decentralized"``) for ``env_id``: the registry record's ``agent``, suffixed
    ``_<variant>`` except for the projected one.  ``variant=None``: the agent that
    ``pretrained`` names, the record's ``pretrained`` variant (the best the project has)."""
    record = ENVS.get(env_id)
    if record is None or record.agent is None:
        shipped = sorted(i for i, r in ENVS.items() if r.agent is not None)
        raise ValueError(f"no pretrained agent for {env_id!r}; shipped for: {shipped}")
    variant = record.pretrained if variant is None else variant
    return PRETRAINED / (record.agent + ("" if variant == "projected" else f"_{variant}"))


def spec_record(spec: EnvSpec) -> dict:
    """An env spec as ``agent.json`` stores it: the parsed ``spec.to_json()``."""
    return json.loads(spec.to_json())


def env_kwargs(spec: EnvSpec) -> dict:
    """What an env is (its spec's keyword arguments without ``RUN_KWARGS``), JSON-normalised
    (tuples as lists) so that a recorded spec and a live one compare equal."""
    kwargs = {k: v for k, v in spec.kwargs.items() if k not in RUN_KWARGS}
    return json.loads(json.dumps(kwargs, default=repr))


class SB3Agent(Agent):
    """A deterministic SB3 policy; observations are normalised by SB3's ``VecNormalize``.

    model: the SB3 model; vecnormalize: its ``VecNormalize`` (``training=False``,
    ``norm_reward=False``) or ``None``; spec: the ``EnvSpec`` of the env it was trained on.
    """

    def __init__(self, model, vecnormalize=None, spec: EnvSpec | None = None, name: str = "ppo"):
        self.model, self.vecnormalize, self.spec, self.name = model, vecnormalize, spec, name
        self.env_id = None if spec is None else spec.id
        self.env_kwargs = {} if spec is None else env_kwargs(spec)
        self.note = ""  # how the model was found, where not a folder's model.zip

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """Observations ``(B, obs_dim)`` as the policy saw them in training."""
        if self.vecnormalize is None:
            return obs
        return self.vecnormalize.normalize_obs(obs)

    def act(self, obs, action_space):
        action, _ = self.model.predict(self.normalize(np.asarray(obs)), deterministic=True)
        return np.asarray(action, dtype=np.float32).reshape((obs.shape[0],) + action_space.shape)

    def check_env(self, env) -> None:
        """Refuse (``ValueError``) an env, single or vector, other than the one this agent was
        trained on: another id, other keyword arguments (``RUN_KWARGS`` aside) or another
        observation or action space."""
        space = getattr(env, "single_observation_space", env.observation_space)
        actions = getattr(env, "single_action_space", env.action_space)
        problems = []
        if self.spec is not None:
            spec = env.spec
            if spec is None or spec.id != self.spec.id:
                problems.append(f"env {None if spec is None else spec.id} instead of {self.env_id}")
            else:
                ours, theirs = self.env_kwargs, env_kwargs(spec)
                for key in sorted(set(ours) | set(theirs)):
                    if ours.get(key) != theirs.get(key):
                        problems.append(f"{key}={theirs.get(key)!r} instead of {ours.get(key)!r}")
        if space.shape != self.model.observation_space.shape:
            problems.append(
                f"observations of shape {space.shape} instead of "
                f"{self.model.observation_space.shape}"
            )
        if actions.shape != self.model.action_space.shape:
            problems.append(
                f"actions of shape {actions.shape} instead of {self.model.action_space.shape}"
            )
        if problems and self.spec is None:
            raise ValueError(
                f"agent {self.name!r} (a plain SB3 model, no env recorded) does not fit "
                f"{getattr(env.spec, 'id', 'this env')}: {'; '.join(problems)}"
            )
        if problems:
            raise ValueError(
                f"agent {self.name!r} was trained on {self.env_id} with {self.env_kwargs}; "
                f"this env differs: {'; '.join(problems)}"
            )


def algorithm(name: str):
    """The SB3 algorithm class recorded as ``name`` (``"ppo"``, ``"sac"``, ...)."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; agent.json may name one of {ALGORITHMS}")
    import stable_baselines3

    return getattr(stable_baselines3, name.upper())


@dataclass(frozen=True)
class SavedModel:
    """Where a saved agent's files are: the model, its VecNormalize statistics (or ``None``)
    and its run record ``agent.json`` (or ``None``: a plain SB3 model); ``note`` says what was
    chosen when it was not the folder's ``model.zip`` (else ``""``)."""

    model: Path
    vecnormalize: Path | None
    record: Path | None
    note: str = ""


def latest_checkpoint(folder: Path) -> tuple[Path | None, Path | None]:
    """The newest ``rl_model_<steps>_steps.zip`` in ``folder`` (``CheckpointCallback``'s
    names) and its VecNormalize file (or ``None``); ``(None, None)`` if there is none."""
    found = []
    for path in Path(folder).glob("rl_model_*_steps.zip"):
        match = re.fullmatch(r"rl_model_(\d+)_steps\.zip", path.name)
        if match:
            found.append((int(match.group(1)), path))
    if not found:
        return None, None
    steps, best = max(found)
    norm = best.parent / f"rl_model_vecnormalize_{steps}_steps.pkl"
    return best, norm if norm.exists() else None


def saved_model(path) -> SavedModel:
    """The files of the agent at ``path``: a run folder (its ``model.zip``; without one, its
    latest checkpoint under ``checkpoints/``, as an interrupted or unfinished run leaves it),
    or a ``.zip`` (a checkpoint of a run folder, a run's ``model.zip`` or any plain SB3
    model, with a ``vecnormalize.pkl`` beside it if there is one)."""
    path = Path(path)
    if path.suffix == ".zip":
        if not path.exists():
            raise FileNotFoundError(f"no model at {path}")
        match = re.fullmatch(r"rl_model_(\d+)_steps\.zip", path.name)
        if match and path.parent.name == "checkpoints":
            norm = path.parent / f"rl_model_vecnormalize_{match.group(1)}_steps.pkl"
            return SavedModel(path, norm if norm.exists() else None, _file(path.parent.parent))
        norm = path.parent / "vecnormalize.pkl"
        return SavedModel(path, norm if norm.exists() else None, _file(path.parent))
    if (path / "model.zip").exists():
        norm = path / "vecnormalize.pkl"
        return SavedModel(path / "model.zip", norm if norm.exists() else None, _file(path))
    ckpt, norm = latest_checkpoint(path / "checkpoints")
    if ckpt is None:
        raise FileNotFoundError(f"no model at {path / 'model.zip'} and no checkpoint in {path}")
    note = f"{path} has no model.zip: using its latest checkpoint, {ckpt.name}"
    return SavedModel(ckpt, norm, _file(path), note)


def _file(folder: Path) -> Path | None:
    """``folder/agent.json`` if it exists."""
    record = folder / "agent.json"
    return record if record.exists() else None


def load_agent(path, name: str | None = None, venv=None) -> SB3Agent:
    """Load a saved agent (a run folder or a model ``.zip``; ``saved_model``).  Runs pickled
    code.

    The algorithm and the environment come from ``agent.json``; the observation statistics
    load through ``VecNormalize.load``, frozen (``training=False``, ``norm_reward=False``),
    onto ``venv``: the SB3 ``VecEnv`` the policy was trained on (default: a one-instance
    vector env made from the recorded spec, behind ``SB3VecEnv``).  A model without
    ``agent.json`` is a plain SB3 PPO model: it records no env, so only its observation and
    action spaces are checked against the env it runs in (``SB3Agent.check_env``).
    """
    from stable_baselines3.common.vec_env import VecNormalize

    from rmp_gym.wrappers.sb3 import SB3VecEnv

    files = saved_model(path)
    path = Path(path)
    label = name or (path.parent.name if path.suffix == ".zip" else path.name)
    if files.record is None:
        return plain_sb3_agent(files, label)
    record = json.loads(files.record.read_text())
    missing = [k for k in ("algo", "env_spec") if k not in record]
    if missing:
        raise ValueError(
            f"{files.record} does not record {' and '.join(missing)}: an agent folder needs "
            "agent.json with the algorithm and the env spec (as python -m train.ppo writes it)"
        )
    spec = EnvSpec.from_json(json.dumps(record["env_spec"]))
    model = algorithm(record["algo"]).load(files.model, device="cpu")
    vecnormalize = None
    if files.vecnormalize is not None:
        if venv is None:
            venv = SB3VecEnv(
                gym.make_vec(spec, num_envs=1, vectorization_mode="vector_entry_point")
            )
        vecnormalize = VecNormalize.load(str(files.vecnormalize), venv)
        vecnormalize.training, vecnormalize.norm_reward = False, False
    agent = SB3Agent(model, vecnormalize, spec, name=label)
    agent.note = files.note
    return agent


def plain_sb3_agent(files: SavedModel, name: str) -> SB3Agent:
    """A plain SB3 PPO model (no ``agent.json``), with the VecNormalize statistics beside it
    if any (unpickled without an env: only its observation statistics are used)."""
    import pickle

    from stable_baselines3 import PPO

    model = PPO.load(files.model, device="cpu")
    vecnormalize = None
    if files.vecnormalize is not None:
        with open(files.vecnormalize, "rb") as fh:
            vecnormalize = pickle.load(fh)
        vecnormalize.training, vecnormalize.norm_reward = False, False
    agent = SB3Agent(model, vecnormalize, None, name=name)
    agent.note = f"{files.model} has no agent.json: a plain SB3 PPO model, its spaces checked"
    return agent
