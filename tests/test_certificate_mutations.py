"""Mutation tests of the certificate checks (issue 15): plant, one at a time, each bug an
audit planted in copies of the core, and assert that the env-level checks of
``certificate_checks`` (the integrated rate check and the finite-difference rate identity,
the same functions ``test_envs_guarantee`` runs on the correct core) fail within a short
rollout (``WITHIN`` steps), in every env, single and vector.  Two bugs beyond the audit's
table: ξ dropped from the CLF constraint but not from the reported V̇ (caught only where the
projection acts and ``żᵀξ > 0``, 2 to 27 steps into these rollouts), and a resolve with the
metric's diagonal only.

The old checks (V did not rise, ``lyapunov_rate ≤ lyapunov_rate_bound``) missed most of these
bugs: the dissipation margin hides a wrong constraint, and the reported rate is close to
its bound by construction.  A planted bug that no check here catches is a defect of the
checks.  The rollouts start near the goals with every robot moving (``start="near_goal"``):
the goal metric's curvature ξ vanishes beyond a few σ of a goal and the pair distances of a
formation at rest do not change, so far from the goals several of these bugs change nothing
at all.  ``"none"`` plants nothing: the same rollouts pass.

Each bug is planted on two paths: in the numpy reference (``"numpy"``: the classes
monkeypatched, rollouts inside ``fused.numpy_path()``) and in the compiled kernels that the
shipped envs run (``"compiled"``: a mutated copy of ``rmp_gym/rmp/_kernels.py``,
``kernel_mutants``).  ``"none"`` on the compiled path runs the shipped kernels themselves, so
a bug edited into ``_kernels.py`` fails here as well.  The compiled path runs the envs whose
trees cover every kernel (goal CLF blocks, circle, pair, circles and wall distances) in two
compilations of the copy: the 2D and 4-robot trees share one, the cluttered tree needs the
other.
"""

from __future__ import annotations

from contextlib import nullcontext

import gymnasium as gym
import kernel_mutants
import numpy as np
import pytest
from certificate_checks import random_policy, run_single, run_vector

import rmp_gym.rmp.clf as clf
import rmp_gym.rmp.leaves as leaves
import rmp_gym.rmp.maps as maps
import rmp_gym.rmp.tree as tree
from rmp_gym.rmp import fused

#: A planted bug must fail a certificate check within this many steps.
WITHIN = 40
CHECKS = ("integrated", "fd")
ENVS = {
    "2d": ("rmp_gym/GoalReaching2D-v0", {}),
    "multi4": ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 4}),
    "formation": ("rmp_gym/FormationPreservation-v0", {}),
    "crowd4": ("rmp_gym/MultiRobotCrowd-v0", {"num_robots": 4}),
    "cluttered": ("rmp_gym/ClutteredGoalReaching2D-v0", {}),
}


def _projection(scale):
    """``project_halfspace`` with its correction ``f − f_d`` scaled (−1: sign flipped)."""
    original = clf.project_halfspace

    def mutant(f_d, normal, bound, metric=None):
        f, lam = original(f_d, normal, bound, metric)
        return f_d + scale * (f - f_d), lam

    return [(clf, "project_halfspace", mutant)]


def _no_curvature_in_pullbacks():
    """Every map's ``J̇ẋ`` zeroed in its forward cache: ``M·J̇ẋ`` drops from every pullback."""
    patches = []
    classes = [maps.TaskMap]
    while classes:
        cls = classes.pop()
        classes.extend(cls.__subclasses__())
        if "forward" not in vars(cls):
            continue
        original = vars(cls)["forward"]

        def forward(self, x, xd, _original=original):
            y, yd, cache = _original(self, x, xd)
            if cache.jdot_xd is not None:
                cache.jdot_xd = np.zeros_like(cache.jdot_xd)
            return y, yd, cache

        patches.append((cls, "forward", forward))
    return patches


def _no_xi_in_clf_constraint(honest_rate=False):
    """``ClfLeaf.project`` without ξ in ``żᵀ(∇Φ + ξ)``: in the constraint and the reported
    V̇ (``honest_rate=False``), or in the constraint only, V̇ still reported with ξ."""
    original = clf.ClfLeaf.project

    def project(self, g, zd, f_d):
        ev = original(self, g._replace(xi=np.zeros_like(g.xi)), zd, f_d)
        if honest_rate:
            ev.vdot = np.vecdot(zd, ev.f + g.xi + g.grad_phi).sum(axis=1)
        ev.geometry = g
        return ev

    return [(clf.ClfLeaf, "project", project)]


def _no_xi_in_gds_force():
    """``Leaf.evaluate`` returns ``f = −∇Φ − Bż`` (ξ dropped) for every GDS leaf."""
    original = leaves.Leaf.evaluate

    def evaluate(self, z, zd, t=0.0, action=None):
        ev = original(self, z, zd, t, action)
        ev.f = ev.f + ev.geometry.xi
        return ev

    return [(leaves.Leaf, "evaluate", evaluate)]


def _diagonal_resolve():
    """``resolve`` with the root metric's diagonal only (a wrong resolve)."""

    def resolve(f, M, strict=True):
        return f / np.diagonal(M, axis1=1, axis2=2)

    return [(tree, "resolve", resolve)]


BUGS = {
    "none": list,
    "projection_sign_flipped": lambda: _projection(-1.0),
    "projection_half_strength": lambda: _projection(0.5),
    "curvature_dropped_from_pullbacks": _no_curvature_in_pullbacks,
    "xi_dropped_from_clf_constraint": _no_xi_in_clf_constraint,
    "xi_dropped_from_clf_constraint_only": lambda: _no_xi_in_clf_constraint(honest_rate=True),
    "xi_dropped_from_gds_force": _no_xi_in_gds_force,
    "resolve_diagonal_only": _diagonal_resolve,
}


#: The envs the kernel mutants run in (see the module docstring).
COMPILED_ENVS = ("2d", "multi4", "cluttered")
compiled = pytest.mark.skipif(not fused.ENABLED, reason="numba off: no compiled path")


def planted(monkeypatch, bug, path):
    """The context in which the envs built run with ``bug`` planted on ``path``."""
    if path == "compiled":
        return nullcontext() if bug == "none" else kernel_mutants.planted(bug)
    for target, name, value in BUGS[bug]():
        monkeypatch.setattr(target, name, value)
    return fused.numpy_path()


def rollout(monkeypatch, bug, env, kind, path):
    env_id, kwargs = ENVS[env]
    run = run_single if kind == "single" else run_vector
    extra = {} if kind == "single" else {"num_envs": 4}
    with np.errstate(all="ignore"), planted(monkeypatch, bug, path):  # a broken core overflows
        return run(env_id, kwargs, random_policy, WITHIN, start="near_goal", stop=CHECKS, **extra)


CASES = [(env, "numpy") for env in ENVS] + [
    pytest.param(env, "compiled", marks=compiled) for env in COMPILED_ENVS
]


@pytest.mark.parametrize("kind", ["single", "vector"])
@pytest.mark.parametrize(("env", "path"), CASES)
@pytest.mark.parametrize("bug", list(BUGS))
def test_planted_bug_fails_the_certificate_checks(monkeypatch, bug, env, path, kind):
    tally = rollout(monkeypatch, bug, env, kind, path)
    if bug == "none":
        assert not tally.failed(CHECKS), tally.first
        assert tally.steps == WITHIN * (1 if kind == "single" else 4)
        return
    assert tally.failed(CHECKS), (
        f"{bug} in {env} ({kind}, {path}) passed the certificate checks for {WITHIN} steps: "
        f"integrated excess ≤ {tally.max_excess:g}, FD ≤ {tally.max_fd_ratio:g} × tolerance"
    )


def trajectory(env_id, kwargs, steps=10):
    """Positions, velocities and V ``(steps, 2, ·)`` of a seeded 2-instance vector env under
    seeded random actions."""
    env = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    env.reset(seed=0)
    rng, out = np.random.default_rng(0), []
    for _ in range(steps):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        state = [info[k].reshape(2, -1) for k in ("position", "velocity", "lyapunov")]
        out.append(np.concatenate(state, axis=1))
    return np.array(out)


@compiled
@pytest.mark.parametrize("env", COMPILED_ENVS)
def test_the_unmutated_copy_is_the_shipped_kernels(env):
    """The mutated copy with no bug selected steps every env bit for bit as the shipped
    kernels do: the planted bugs are the only difference."""
    env_id, kwargs = ENVS[env]
    with kernel_mutants.planted("none"):
        copy = trajectory(env_id, kwargs)
    np.testing.assert_array_equal(copy, trajectory(env_id, kwargs))
