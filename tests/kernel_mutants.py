"""Bugs planted in the compiled kernels the environments run (``rmp_gym/rmp/_kernels.py``).

``test_certificate_mutations`` plants each bug of its table twice: in the numpy reference
(monkeypatched classes) and here, in the code the shipped envs execute.  The kernels cannot be
patched from Python (numba compiles them), so ``mutant()`` compiles one copy of the module's
source in which every planted bug is a textual edit guarded by a bug code, and ``planted(code)``
installs that copy in place of the shipped module (``fused.K``, the simulator's kernels) with
``code`` selected.  The code is read at run time, once per kernel call, through ``objmode``
(a call back into Python), so the copy compiles once per tree type for all bugs; code 0 plants
nothing (``test_the_unmutated_copy_is_the_shipped_kernels`` holds it to the shipped module
bit for bit).  Each edit must match the shipped source exactly once: a kernel that changes
under these tests fails them loudly here instead of silently planting nothing.
"""

from __future__ import annotations

import inspect
import sys
import types
from contextlib import contextmanager

import rmp_gym.sim.integrator as integrator
from rmp_gym.rmp import _kernels, fused

#: The bug codes of the planted kernel bugs (the names of ``test_certificate_mutations.BUGS``).
CODES = {
    "none": 0,
    "projection_sign_flipped": 1,
    "projection_half_strength": 2,
    "curvature_dropped_from_pullbacks": 3,
    "xi_dropped_from_clf_constraint": 4,
    "xi_dropped_from_clf_constraint_only": 5,
    "xi_dropped_from_gds_force": 6,
    "resolve_diagonal_only": 7,
}

_SELECTOR = """
from numba import objmode

_CODE = [0]


def _selected():
    return _CODE[0]


@njit(error_model="numpy")
def _bug():
    with objmode(code="int64"):
        code = _selected()
    return code
"""

#: ``(shipped text, planted text)``: each shipped text occurs exactly once in the module.
EDITS = [
    # every mutated kernel reads the bug code once per call
    (
        'dimension d (inlined where d is a constant)."""\n    B = x.shape[0]\n',
        'dimension d (inlined where d is a constant)."""\n    bug = _bug()\n    B = x.shape[0]\n',
    ),
    (
        "    B = x.shape[0]\n    P = pi.shape[0]\n    f, M, xi",
        "    bug = _bug()\n    B = x.shape[0]\n    P = pi.shape[0]\n    f, M, xi",
    ),
    (
        "    P = pi.shape[0]\n    W = PAIR_LANES\n",
        "    bug = _bug()\n    P = pi.shape[0]\n    W = PAIR_LANES\n",
    ),
    (
        "    B, n = F.shape\n    a = np.empty((B, n))\n    ok =",
        "    bug = _bug()\n    B, n = F.shape\n    a = np.empty((B, n))\n    ok =",
    ),
    # 1, 2: the projection's correction −λ·dirn with its sign flipped, or at half strength
    (
        "fi = nominal[b, k, i] - lk * dirn if projection",
        "fi = nominal[b, k, i] - (-1.0 if bug == 1 else 0.5 if bug == 2 else 1.0) * lk * dirn"
        " if projection",
    ),
    # 3: the distance maps' curvature J̇ẋ dropped from the pullback
    ("h = fq - m * jd", "h = fq - (0.0 if bug == 3 else m) * jd"),
    ("h = fs - m * jd", "h = fs - (0.0 if bug == 3 else m) * jd"),
    # 4: ξ dropped from żᵀ(∇Φ + ξ) (the constraint and the reported V̇); 5: the constraint only
    ("cz, denom, zfd = 0.0, 0.0, 0.0", "cz, denom, zfd, czxi = 0.0, 0.0, 0.0, 0.0"),
    (
        "cz += zd[i] * (gphi[b, k, i] + xi[b, k, i])",
        "cz += zd[i] * (gphi[b, k, i] + (0.0 if bug == 4 else xi[b, k, i]))\n"
        "                    czxi += zd[i] * xi[b, k, i]",
    ),
    ("bk = -cz - a_k", "bk = -(cz - czxi if bug == 5 else cz) - a_k"),
    # 6: ξ dropped from the GDS leaves' force −∇Φ − Bż − ξ
    ("fq = -gq - dq - xq", "fq = -gq - dq - (0.0 if bug == 6 else xq)"),
    ("fs = -gs - ds - xs", "fs = -gs - ds - (0.0 if bug == 6 else xs)"),
    (
        "f[b, k, i] = -gphi[b, k, i] - damping[b, k, i] - xi[b, k, i]",
        "f[b, k, i] = -gphi[b, k, i] - damping[b, k, i] - (0.0 if bug == 6 else xi[b, k, i])",
    ),
    # 7: resolve with the metric's diagonal only
    (
        "        for i in range(n):\n            good = good and math.isfinite(a[b, i])",
        "        if bug == 7:\n            for i in range(n):\n"
        "                a[b, i] = F[b, i] / MM[b, i, i]\n"
        "        for i in range(n):\n            good = good and math.isfinite(a[b, i])",
    ),
]

_MUTANT = None


def mutant_source() -> str:
    """The kernels' source with every edit of ``EDITS`` applied (``AssertionError`` if a
    shipped text is not found exactly once)."""
    # compiled without numba's cache, and without inlining: each kernel compiles once instead
    # of once per constant it is inlined with (the planar copies compute what the general
    # loop does, bit for bit, and the mutants' speed does not matter)
    source = inspect.getsource(_kernels).replace("cache=True", "cache=False")
    source = source.replace(', inline="always"', "")
    for shipped, planted in EDITS:
        count = source.count(shipped)
        assert count == 1, f"the kernels changed: {shipped!r} occurs {count} times"
        source = source.replace(shipped, planted)
    marker = "from numba import njit\n"
    return source.replace(marker, marker + _SELECTOR, 1)


def mutant() -> types.ModuleType:
    """The mutated copy of the kernels, built once per session."""
    global _MUTANT
    if _MUTANT is None:
        name = "rmp_gym.rmp._kernels_mutant"
        module = sys.modules[name] = types.ModuleType(name)  # objmode finds its globals there
        exec(compile(mutant_source(), "<kernels mutant>", "exec"), module.__dict__)
        _MUTANT = module
    return _MUTANT


@contextmanager
def planted(bug: str):
    """Within this context the envs built run the mutated kernels with ``bug`` selected."""
    module = mutant()
    before = fused.K, integrator._kernels
    module._CODE[0] = CODES[bug]
    fused.K = integrator._kernels = module
    try:
        yield module
    finally:
        fused.K, integrator._kernels = before
        module._CODE[0] = 0
