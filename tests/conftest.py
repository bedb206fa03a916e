"""Shared fixtures."""

from __future__ import annotations

import pytest


@pytest.fixture
def headless(monkeypatch):
    """A machine without a display, as a CI server is: no ``DISPLAY`` or
    ``WAYLAND_DISPLAY``, matplotlib on its Agg backend (restored afterwards)."""
    import matplotlib

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    backend = matplotlib.get_backend()
    matplotlib.use("agg")
    yield
    matplotlib.use(backend)


@pytest.fixture
def desktop_human(monkeypatch):
    """``render_mode="human"`` as on a desktop, in the test session's non-interactive backend:
    the display check finds a window backend and ``plt.pause`` records its intervals instead
    of waiting.  Yields the intervals."""
    import matplotlib.pyplot as plt

    from rmp_gym.envs import rendering

    pauses = []
    monkeypatch.setattr(rendering, "display_backend", lambda: None)
    monkeypatch.setattr(plt, "pause", pauses.append)
    return pauses
