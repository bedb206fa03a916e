"""Shared fixtures."""

from __future__ import annotations

import pytest


@pytest.fixture
def headless_human(monkeypatch):
    """``render_mode="human"`` as on a desktop, in the test session's non-interactive backend:
    the display check passes and ``plt.pause`` records its intervals instead of waiting (for
    Gymnasium's checker, which makes every declared render mode).  Yields the intervals."""
    import matplotlib.pyplot as plt

    from rmp_gym.envs import rendering

    pauses = []
    monkeypatch.setattr(rendering, "check_display", lambda: None)
    monkeypatch.setattr(plt, "pause", pauses.append)
    return pauses
