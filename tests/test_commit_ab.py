"""``benchmarks.commit_ab``: workers on two checkouts, stepped in alternating rounds."""

from __future__ import annotations

import pytest

from benchmarks import commit_ab


def test_two_checkouts_of_one_commit_step_alike_and_are_timed():
    """Two worktrees of HEAD (on the numpy path: nothing to compile): each worker imports
    its own checkout's rmp_gym, and their states agree bit for bit."""
    with commit_ab.worktree("HEAD") as base, commit_ab.worktree("HEAD") as other:
        params, batch = {"num_robots": 3}, 4
        worker = commit_ab.Worker(base, params, batch, numpy_path=True)
        try:
            assert worker.origin.startswith(str(base))
            first, second = worker.round(2)[1], worker.round(2)[1]
            assert first != second  # the digest follows the state
        finally:
            worker.close()
        before, now, equal = commit_ab.compare(
            base, params, batch, 2, 2, now=other, numpy_path=True
        )
    assert equal and before > 0 and now > 0


def test_a_worker_that_imports_another_checkout_is_refused(tmp_path):
    """A folder without rmp_gym: the worker imports the project's installed copy, which is
    not that checkout's, and the comparison refuses it."""
    with pytest.raises(RuntimeError, match="imported rmp_gym from"):
        commit_ab.Worker(tmp_path, {"num_robots": 3}, 2, numpy_path=True)
