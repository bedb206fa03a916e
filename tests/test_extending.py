"""The recipes of docs/extending.md, built through the public API from docs/examples/:
a toy leaf (finite differences, certified inside ClfLeaf), a toy task map (finite
differences, exact V̇ in a tree), a toy task + environment registered in one call (Gymnasium's
and SB3's checkers, the certificate) and another learning algorithm (SAC)."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from rmp_gym.rmp import ClfLeaf, Compose, Damper, DistancePreservation, Node, Offset, RMPTree
from rmp_gym.sim import lyapunov_rose

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "docs" / "examples"))

import toy_env  # noqa: E402
from toy_leaf import SoftWell  # noqa: E402
from toy_map import HalfSquaredDistance  # noqa: E402

RNG = np.random.default_rng(0)
H = 1e-6


def fd_grad(fun, z):
    """Central-difference gradient of ``fun: (B, K, d) -> (B, K)``, shape ``(B, K, d)``."""
    out = np.zeros_like(z)
    for i in range(z.shape[-1]):
        e = np.zeros_like(z)
        e[..., i] = H
        out[..., i] = (fun(z + e) - fun(z - e)) / (2 * H)
    return out


def test_toy_leaf_terms_match_finite_differences():
    leaf = SoftWell()
    z, zd = RNG.normal(size=(5, 3, 2)), RNG.normal(size=(5, 3, 2))
    g = leaf.geometry(z, zd)
    np.testing.assert_allclose(g.grad_phi, fd_grad(leaf.potential, z), atol=1e-7)
    # ξ_G = (Σ_i ∂G/∂z_i ż_i) ż − ½ ∇_z(żᵀGż), from the metric alone
    G_dot = (leaf.metric(z + H * zd, zd) - leaf.metric(z - H * zd, zd)) / (2 * H)
    energy = lambda x: np.vecdot(zd, (leaf.metric(x, zd) @ zd[..., None])[..., 0])  # noqa: E731
    xi = (G_dot @ zd[..., None])[..., 0] - 0.5 * fd_grad(energy, z)
    np.testing.assert_allclose(g.xi, xi, atol=1e-6)
    np.testing.assert_allclose(g.M, leaf.metric(z, zd))  # position-only metric: Ξ_G = 0
    np.testing.assert_allclose(g.energy, energy(z))


def vdot_by_finite_differences(tree, q, qd, a):
    """d/dt V along ``q̈ = a`` at ``(q, q̇)``, central differences, ``(B,)``."""
    plus = tree.lyapunov(q + H * qd + 0.5 * H**2 * a, qd + H * a)
    minus = tree.lyapunov(q - H * qd + 0.5 * H**2 * a, qd - H * a)
    return (plus - minus) / (2 * H)


def soft_well_tree(goal):
    root = Node()
    root.add(Offset(goal), ClfLeaf(SoftWell(), nominal="spiral"))
    root.add(Offset(np.zeros(2)), Damper(name="damper"))
    return RMPTree(root, 2)


@pytest.mark.parametrize("action", ["random", "along_velocity", "saturated"])
def test_toy_leaf_is_certified_inside_clf_leaf(action):
    B = 64
    goal = RNG.normal(size=(B, 2))
    tree = soft_well_tree(goal)
    q, qd = RNG.normal(size=(B, 2)) * 2, RNG.normal(size=(B, 2)) * 2
    a = {
        "random": RNG.uniform(-1, 1, (B, 2)),
        "along_velocity": qd / np.linalg.norm(qd, axis=1, keepdims=True),  # pumps energy
        "saturated": np.ones((B, 2)),
    }[action]
    ev = tree.evaluate(q, qd, 0.0, {"goal": a[:, None, :] * 20})  # beyond the clip: adversarial
    assert np.all(ev.vdot <= ev.bound + 1e-9)
    np.testing.assert_allclose(
        ev.vdot, vdot_by_finite_differences(tree, q, qd, ev.a), rtol=1e-5, atol=1e-5
    )


def test_toy_map_matches_finite_differences_and_gives_the_exact_vdot():
    m = HalfSquaredDistance([0.5, -1.0])
    x, xd = RNG.normal(size=(6, 2)), RNG.normal(size=(6, 2))
    J_fd = np.stack([(m.value(x + H * e) - m.value(x - H * e)) / (2 * H) for e in np.eye(2)], -1)
    np.testing.assert_allclose(m.jacobian(x), J_fd, atol=1e-7)
    jd_fd = (
        np.einsum("bmn,bn->bm", m.jacobian(x + H * xd), xd)
        - np.einsum("bmn,bn->bm", m.jacobian(x - H * xd), xd)
    ) / (2 * H)
    np.testing.assert_allclose(m.jdot_xd(x, xd), jd_fd, atol=1e-7)
    # in a tree, the pullback's curvature term makes the analytic V̇ the true one
    root = Node()
    root.add(Compose(m, Offset(np.array([1.0]))), DistancePreservation(name="ring"))
    root.add(Offset(np.zeros(2)), Damper(name="damper"))
    tree = RMPTree(root, 2)
    ev = tree.evaluate(x, xd)
    np.testing.assert_allclose(
        ev.vdot, vdot_by_finite_differences(tree, x, xd, ev.a), rtol=1e-5, atol=1e-6
    )


@pytest.fixture(scope="module")
def toy_id():
    return toy_env.register().id


def test_toy_env_registers_in_one_call_and_passes_the_checkers(toy_id, headless):
    from rmp_gym.registry import ENVS

    assert ENVS[toy_id] is toy_env.RECORD and gym.spec(toy_id).max_episode_steps == 200
    env = gym.make(toy_id)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Box observation space .*infinity")
        warnings.filterwarnings("ignore", message=".*needs a display")  # headless fallback
        check_env(env.unwrapped)
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3.check_env(env.unwrapped, warn=False)


def test_toy_env_keeps_the_certificate_single_and_vector(toy_id):
    env = gym.make(toy_id, nominal="spiral")
    _, info = env.reset(seed=1)
    for _ in range(60):
        v = info["lyapunov"]
        _, _, term, trunc, info = env.step(env.action_space.sample())
        assert not lyapunov_rose(v, info["lyapunov"])
        assert info["lyapunov_rate"] <= info["lyapunov_rate_bound"] + 1e-9
        if term or trunc:
            _, info = env.reset()
    venv = gym.make_vec(toy_id, num_envs=8, vectorization_mode="vector_entry_point")
    assert venv.unwrapped.max_episode_steps == 200  # the record's, not a copy
    _, info = venv.reset(seed=2)
    for _ in range(30):
        v = info["lyapunov"]
        _, _, term, trunc, info = venv.step(np.ones((8, 2), np.float32))
        assert not lyapunov_rose(v, info["lyapunov"])[~(term | trunc)].any()


def test_another_algorithm_trains_through_the_adapter():
    pytest.importorskip("stable_baselines3")
    from train_sac import train_sac

    model, venv = train_sac(timesteps=300, num_envs=2)
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2, 2) and np.all(np.abs(action) <= 1.0)
