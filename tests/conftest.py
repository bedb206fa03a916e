"""Shared fixtures, and how the suite is split between workers."""

from __future__ import annotations

import pytest

#: The docs test's page runs: independent (each page in its own scratch folder) and together
#: the longest file of the suite, so each is a worker's unit of its own.
_PAGE_TEST = "test_every_block_of_the_page_runs_as_written"


def pytest_collection_modifyitems(config, items):
    """The units of ``pytest -n 2 --dist loadgroup`` (README): a test file, whose module
    fixtures are then built once, or one page of the docs test (nothing without xdist, as in
    the numpy-only environment of .ci/run, which does not know the mark)."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        group = item.path.name
        if item.originalname == _PAGE_TEST:
            group += "-" + item.callspec.id
        item.add_marker(pytest.mark.xdist_group(group))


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
