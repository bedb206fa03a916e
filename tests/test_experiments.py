"""The experiments (quick mode): metrics files, the guarantees along every run, the paper's
claims (spiral beats the GDS deadlock, the formation holds) and that the figures are drawn."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image

from rmp_gym.experiments import EXPERIMENTS, run_all, run_experiment
from rmp_gym.experiments.__main__ import main
from rmp_gym.experiments.plots import COLORS
from rmp_gym.experiments.report import write_markdown

COMMON = [
    "time_to_goal",
    "path_length",
    "min_clearance",
    "max_v_increase",
    "max_relative_v_increase",
    "jerk_rms",
    "total_substeps",
    "depth_limit_hits",
    "steps",
    "max_substeps",
    "subdivided_steps",
]
EXTRA = {
    "goal_reaching_2d": [],
    "multi_robot": [
        "min_centre_distance",
        "time_within_centre_radius",
        "speed_within_centre_radius_mean",
        "speed_within_centre_radius_min",
        "stall_time",
    ],
    "formation": [
        "formation_error_max",
        "formation_error_rms",
        "arrival_times",
        "leader_peak_speed",
    ],
}


@pytest.fixture(scope="module")
def experiments(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiments")
    return out, run_all(out, quick=True, progress=False)


def rgb(hex_color):
    return np.array([int(hex_color[i : i + 2], 16) / 255 for i in (1, 3, 5)])


def count_color(img, color, tol=0.03):
    """Pixels of ``img`` (H, W, 3|4 floats) within ``tol`` of ``color`` in every channel."""
    return int((np.abs(img[..., :3] - rgb(color)).max(axis=-1) < tol).sum())


def load(path):
    img = image.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    return img


# --- metrics files --------------------------------------------------------------------------


def test_json_files_parse_and_hold_metrics(experiments):
    out, results = experiments
    assert set(results) == set(EXPERIMENTS)
    for name in EXPERIMENTS:
        data = json.loads((out / f"{name}.json").read_text())
        assert data["experiment"] == name and data["quick"] is True
        assert data["runs"], name
        for run, m in data["runs"].items():
            for key in COMMON + EXTRA[name]:
                assert key in m, f"{name}/{run} lacks {key}"
        perf = data["performance"]["total"]
        assert perf["instance_seconds_per_wall_second"] > 0
        assert 0.0 <= perf["fraction_subdivided"] <= 1.0
        assert data["figures"] == results[name]["figures"]


def test_guarantee_holds_along_every_run(experiments):
    """V never rises beyond 1e-9·max(1,|V|) in a step, nothing collides, step control stays
    cheap and never reaches its depth limit.  (Regression thresholds: with this code at commit
    3a94ba5 every run needs one substep per step; 4 and 1 % are margins.)"""
    _, results = experiments
    n = 0
    for name, result in results.items():
        for run, m in result["runs"].items():
            n += 1
            assert m["max_relative_v_increase"] <= 1e-9, (name, run)
            assert m["v_violations"] == 0, (name, run)
            assert m["min_clearance"] > 0, (name, run)
            assert m["depth_limit_hits"] == 0, (name, run)
            assert m["max_substeps"] <= 4, (name, run)
            assert m["total_substeps"] <= 1.01 * m["steps"], (name, run)
            assert m["v_final"] < m["v_start"], (name, run)
    assert n == 16 + 2 + 2


# --- the paper's claims ---------------------------------------------------------------------


def test_2d_every_controller_reaches_the_goal(experiments):
    _, results = experiments
    runs = results["goal_reaching_2d"]["runs"]
    for run, m in runs.items():
        # regression threshold: the slowest run takes 25.3 s with this code at commit 3a94ba5
        assert m["time_to_goal"] is not None and m["time_to_goal"] < 30.0, run
        assert m["final_goal_distance"] < 0.1, run  # the task's success radius
    # from the reference start: regression pin, GDS's time to goal with this code at commit
    # 3a94ba5 (23.45 s; a time to goal is a multiple of dt = 0.05 s, ±0.2 s is four steps);
    # the potential nominal is faster
    assert runs["gds/start0"]["time_to_goal"] == pytest.approx(23.45, abs=0.2)
    assert runs["clf_potential/start0"]["time_to_goal"] < runs["gds/start0"]["time_to_goal"]
    # independent value: the reference trajectory's closest approach, clearance 0.24466
    # (docs/theory.md §4), at the design's RK4 accuracy 3e-6 (measured: 2.8e-6)
    assert runs["gds/start0"]["min_clearance"] == pytest.approx(0.24466, abs=3e-6)
    # the spiral swings wide: a longer path than the straight-ish GDS one
    assert runs["clf_spiral/start3"]["path_length"] > runs["gds/start3"]["path_length"] + 1.0


def test_multi_robot_spiral_beats_gds_deadlock(experiments):
    """From the exactly symmetric start the spiral robots all arrive (≈ 36 s); the GDS robots
    are still stuck near the centre when the quick run ends (45 s; they need ≈ 110–125 s).

    The paper's claim is qualitative; the thresholds are regression thresholds, margins
    around this code's values at commit 3a94ba5: spiral 35.65 s, closest to the centre
    4.73, never within the centre radius; GDS closest 1.01, 30.5 s within the centre radius
    at mean speed 0.068, stalled 23.75 s, jerk 24× the spiral's."""
    _, results = experiments
    runs = results["multi_robot"]["runs"]
    spiral, gds = runs["clf_spiral/symmetric"], runs["gds/symmetric"]
    assert spiral["time_to_goal"] is not None and spiral["time_to_goal"] < 40.0
    assert gds["time_to_goal"] is None
    assert gds["simulated_time"] > spiral["time_to_goal"] + 5.0
    # deadlock: GDS robots crowd the centre and stall; the spiral ones circle around it
    assert spiral["min_centre_distance"] > 4.0
    assert spiral["time_within_centre_radius"] == 0.0
    assert gds["min_centre_distance"] < 3.0
    assert gds["time_within_centre_radius"] > 10.0
    assert gds["speed_within_centre_radius_mean"] < 0.2
    assert gds["stall_time"] > 10.0
    assert gds["jerk_rms"] > 3 * spiral["jerk_rms"]


def test_formation_leader_arrives_and_pentagon_holds(experiments):
    """Both leaders arrive; edge-length error stays below 1 mm.  Regression thresholds:
    margins around this code's values at commit 3a94ba5 (arrival 15.2 s and 15.8 s, edge
    error 0.26 mm and 0.24 mm, leader peak speed 0.15)."""
    _, results = experiments
    for run, m in results["formation"]["runs"].items():
        assert m["legs_completed"] == 1, run
        assert 10.0 < m["time_to_goal"] < 22.0, run
        assert m["formation_error_max"] < 1e-3, run
        assert m["leader_peak_speed"] < 0.4, run


def test_formation_under_the_robotarium_profile(experiments):
    """The same runs on the testbed's unicycles: the leader arrives, the virtual step keeps V,
    no command exceeds a limit, nothing collides; the executed V's rises and the caps are
    counted (not forbidden) and the pentagon is kept to centimetres."""
    _, results = experiments
    runs = results["formation"]["robotarium"]["runs"]
    assert set(runs) == set(results["formation"]["runs"])
    for run, m in runs.items():
        assert m["legs_completed"] == 1, run
        assert 10.0 < m["time_to_goal"] < 22.0, run
        assert m["virtual_v_violations"] == 0, run
        assert m["actuator_limit"] == 0 and m["too_close"] == 0, run
        assert m["max_wheel_speed"] <= 12.5 and m["leader_peak_speed"] <= 0.2 + 1e-12, run
        assert m["min_clearance"] > 0 and m["min_collider_distance"] > 0.135, run
        assert m["formation_error_max"] < 0.05, run
        # with the arena's walls in the tree the first leg is slow enough that the caps may
        # not bind (tests/test_robotarium.py drives them until they do)
        assert 0.0 <= m["capped_step_rate"] <= 1.0 and isinstance(m["v_violations"], int), run


# --- figures --------------------------------------------------------------------------------


def test_every_figure_is_a_nonempty_png(experiments):
    out, results = experiments
    for result in results.values():
        assert len(result["figures"]) >= 2
        for fig in result["figures"]:
            path = out / fig
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", fig
            img = load(path)
            drawn = (np.abs(img[..., :3] - 1.0).max(axis=-1) > 0.05).mean()
            assert drawn > 0.02, f"{fig} is almost blank"


def test_2d_trajectory_figures_show_four_paths(experiments):
    out, results = experiments
    figs = [f for f in results["goal_reaching_2d"]["figures"] if "start" in f]
    assert len(figs) == 4
    for fig in figs:
        img = load(out / fig)
        for key in ("clf_potential", "clf_spiral", "clf_sinusoidal", "gds"):
            # a legend sample is ~60 pixels; a drawn path is many hundreds
            assert count_color(img, COLORS[key]) > 300, (fig, key)


def test_multi_robot_figure_shows_ten_robot_paths(experiments):
    from matplotlib import colormaps

    out, _ = experiments
    img = load(out / "multi_robot_trajectories.png")
    tab10 = colormaps["tab10"]
    for i in range(10):
        c = "#" + "".join(f"{int(round(255 * v)):02x}" for v in tab10(i)[:3])
        assert count_color(img, c) > 300, f"robot {i}"


def test_formation_and_lyapunov_figures_show_lines(experiments):
    out, _ = experiments
    img = load(out / "formation_snapshots.png")
    assert count_color(img, "#1f77b4") > 300  # the leader's path
    assert count_color(img, "#ff7f0e") > 100  # the leader robot
    for fig in ("formation_error.png", "formation_lyapunov.png", "multi_robot_lyapunov.png"):
        img = load(out / fig)
        for key in ("clf_spiral", "gds"):
            assert count_color(img, COLORS[key]) > 200, (fig, key)


# --- command line and markdown --------------------------------------------------------------


def test_markdown_sections_are_rewritten_in_place(experiments, tmp_path):
    out, results = experiments
    doc = tmp_path / "docs" / "experiments.md"
    doc.parent.mkdir()
    doc.write_text("# Experiments\n\nHand-written introduction.\n")
    write_markdown(doc, results, out)
    first = doc.read_text()
    write_markdown(doc, results, out)
    assert doc.read_text() == first  # idempotent
    assert first.startswith("# Experiments\n\nHand-written introduction.\n")
    for name in EXPERIMENTS:
        assert first.count(f"<!-- BEGIN GENERATED: {name} -->") == 1
    links = [
        line.split("](")[1].rstrip(")") for line in first.splitlines() if line.startswith("![")
    ]
    assert len(links) == sum(len(r["figures"]) for r in results.values())
    for link in links:
        assert (doc.parent / link).resolve().is_file(), link
    assert "| clf_spiral/symmetric |" in first


def test_cli_rejects_unknown_experiment(tmp_path):
    with pytest.raises(SystemExit):
        main(["nope", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="unknown experiment"):
        run_experiment("nope", tmp_path)


def test_cli_help_runs():
    r = subprocess.run(
        [sys.executable, "-m", "rmp_gym.experiments", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0
    assert "goal_reaching_2d" in r.stdout and "--out" in r.stdout


def test_progress_fallback_without_tqdm(monkeypatch, capsys):
    import builtins

    from rmp_gym.experiments.metrics import Progress

    real_import = builtins.__import__

    def no_tqdm(name, *args, **kwargs):
        if name == "tqdm":
            raise ImportError("no tqdm")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tqdm)
    bar = Progress(20, "demo")
    for _ in range(20):
        bar.update()
    bar.close()
    err = capsys.readouterr().err
    assert "demo: 0%" in err and "demo: 100%" in err


def test_written_paths_match(experiments):
    out, results = experiments
    written = {p.name for p in Path(out).iterdir()}
    for name, result in results.items():
        assert f"{name}.json" in written
        assert set(result["figures"]) <= written
