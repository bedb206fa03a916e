"""Test parametrization derived from the registry (``rmp_gym.registry.ENVS``).

``REGISTERED``: every registered id with the keyword arguments that make it small for tests
(its record's ``test_kwargs``); ``FULL_SIZE``: the ids whose test size differs from their
default, at their default size.  A new registry entry is picked up by every generic test.
"""

from __future__ import annotations

import pytest

import rmp_gym  # noqa: F401  (registers the environments)
from rmp_gym.registry import ENVS

REGISTERED = [pytest.param(r.id, dict(r.test_kwargs), id=r.name) for r in ENVS.values()]
FULL_SIZE = [pytest.param(r.id, {}, id=f"{r.name}-default") for r in ENVS.values() if r.test_kwargs]
