"""``benchmarks.kernel_ab``: the side-by-side run of two kernel modules reports whether they
agree bit for bit."""

from __future__ import annotations

import types

import numpy as np

from benchmarks import kernel_ab
from rmp_gym.rmp import _kernels


def test_the_same_kernels_agree_and_a_substep_one_ulp_off_does_not():
    args = kernel_ab.inputs("rmp_gym/GoalReaching2D-v0", 8, {})
    t_base, t_now, equal = kernel_ab.compare(_kernels, args, rounds=2)
    assert equal and t_base > 0 and t_now > 0

    def rk4_substep(*arguments):
        q1, *rest = _kernels.rk4_substep(*arguments)
        q1 = q1.copy()
        q1[3, 1] = np.nextafter(q1[3, 1], np.inf)
        return (q1, *rest)

    off = types.SimpleNamespace(tree_stage=_kernels.tree_stage, rk4_substep=rk4_substep)
    assert not kernel_ab.compare(off, args, rounds=2)[2]
