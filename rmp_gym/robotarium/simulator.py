"""The Robotarium's own simulator where it is installed, the stand-in where it is not.

``rps`` is the simulator's package: version 1 on the registry (``robotarium-python-simulator``,
with cvxopt: the ``robotarium`` extra), version 2 from its repository.  Scripts end
differently on the two (version 2's ``debug()``, version 1's ``call_at_scripts_end()``) and
keep their error counters under different names; ``finish`` and ``error_counts`` hide that.
Numpy only.
"""

from __future__ import annotations

import importlib.util

from .checks import CHECKS, TESTBED_NAMES

#: Version 1's names of the error counters.
V1_NAMES = {"outside_arena": "boundary", "too_close": "collision", "actuator_limit": "actuator"}


def load_simulator(prefer: str = "auto"):
    """The module that provides ``Robotarium``: ``rps.robotarium`` where ``rps`` is
    installed (``prefer="auto"`` or ``"rps"``), else, or with ``prefer="stand-in"``,
    ``rmp_gym.robotarium.testbed``.  An ``rps`` that is installed but does not import
    (cvxopt missing, say) raises an ``ImportError`` that names what is missing;
    ``prefer="rps"`` without ``rps`` raises one too."""
    if prefer not in ("auto", "rps", "stand-in"):
        raise ValueError(f"prefer must be 'auto', 'rps' or 'stand-in', got {prefer!r}")
    if prefer == "stand-in" or (prefer == "auto" and importlib.util.find_spec("rps") is None):
        from . import testbed

        return testbed
    try:
        from rps import robotarium
    except ImportError as err:
        raise ImportError(
            f"the Robotarium simulator (rps) is not importable: {err}; install it with "
            "pip install 'rmp_gym[robotarium]' (robotarium-python-simulator and cvxopt)"
        ) from err
    return robotarium


def version(r) -> str:
    """Which simulator ``r`` is: ``"stand-in"``, ``"v2"`` or ``"v1"``."""
    if type(r).__module__.startswith("rmp_gym"):
        return "stand-in"
    return "v2" if hasattr(r, "debug") else "v1"


def finish(r):
    """End a script as its simulator asks (``debug()``, or ``call_at_scripts_end()``)."""
    end = getattr(r, "debug", None) or r.call_at_scripts_end
    return end()


def error_counts(r) -> dict[str, int]:
    """The simulator's error counters under ``CHECKS``' names: ``{check: count}``."""
    kind = version(r)
    if kind == "stand-in":
        return {c: int(r.errors[TESTBED_NAMES[c]]) for c in CHECKS}
    names = TESTBED_NAMES if kind == "v2" else V1_NAMES
    return {c: int(r._errors.get(names[c], 0)) for c in CHECKS}
