"""The discrete-time certificate's one rule: how much a step may raise ``V``.

A step from ``V_before`` to ``V_after`` keeps the certificate when
``V_after ≤ V_before + LYAPUNOV_TOL · max(1, |V_before|)``: round-off of the energy sums, not
a real rise (docs/design.md §3.5).  The simulator's step control, the environments'
evaluation, training-time safety counts and the experiments' metrics all use this rule.
"""

from __future__ import annotations

import numpy as np

#: Relative tolerance of the guarantee: a step may raise V by at most
#: ``LYAPUNOV_TOL · max(1, |V|)``.
LYAPUNOV_TOL = 1e-9


def lyapunov_budget(v_before) -> np.ndarray:
    """The largest rise of V allowed from ``v_before`` (any shape): ``tol · max(1, |V|)``."""
    return LYAPUNOV_TOL * np.maximum(1.0, np.abs(v_before))


def lyapunov_rose(v_before, v_after) -> np.ndarray:
    """Where V rose past its budget (bool, broadcast shape of the two arguments)."""
    v_before = np.asarray(v_before, dtype=float)
    return np.asarray(v_after, dtype=float) > v_before + lyapunov_budget(v_before)
