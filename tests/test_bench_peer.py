"""The side-by-side benchmark against VMAS (benchmarks/bench_peer.py): its small form runs and
steps both systems (skipped without the ``peer`` extra), and its section of the docs page is
replaced in place and kept by bench_envs' rewrite.  No timing is asserted."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import bench_peer


def test_the_small_form_steps_both_systems_and_reports_each_cell():
    pytest.importorskip("vmas")
    torch = pytest.importorskip("torch")
    threads = torch.get_num_threads()
    try:
        rows = bench_peer.main(["--quick", "--rounds", "1", "--round", "0.001"])
    finally:
        torch.set_num_threads(threads)
    assert [(mode, N, B) for mode, _, N, B, _, _ in rows] == [
        ("one core", 1, 1),
        ("one core", 1, 64),
    ]
    for *_, ours, peer in rows:
        assert np.isfinite(ours) and ours > 0 and np.isfinite(peer) and peer > 0


def test_the_steppers_advance_their_batches():
    pytest.importorskip("vmas")
    run, env = bench_peer.ours(1, 4, None)
    run(3)
    np.testing.assert_allclose(env.unwrapped.core.t, 3 * env.unwrapped.core.dt)
    env.close()
    run, env = bench_peer.vmas_navigation(2, 4)
    before = [a.state.pos.clone() for a in env.agents]
    run(3)
    assert all((a.state.pos != p).any() for a, p in zip(env.agents, before))
    assert env.steps.tolist() == [3] * 4


SECTION = f"""# page

intro

{bench_peer.HEADING}

prose

{bench_peer.BEGIN}
old table
{bench_peer.END}
"""


def test_write_replaces_only_the_section(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(SECTION)
    text = f"{bench_peer.BEGIN}\nnew table\n{bench_peer.END}"
    bench_peer.write(str(page), text)
    assert page.read_text() == SECTION.replace("old table", "new table")
    page.write_text("# no section\n")
    with pytest.raises(SystemExit, match="no"):
        bench_peer.write(str(page), text)


def test_bench_envs_keeps_the_section_it_does_not_write(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(SECTION + "\n")
    kept = bench_peer.kept_section(str(page))
    assert kept.startswith(f"\n{bench_peer.HEADING}") and kept.rstrip().endswith(bench_peer.END)
    assert "old table" in kept and "intro" not in kept
    assert bench_peer.kept_section(str(tmp_path / "missing.md")) == ""
