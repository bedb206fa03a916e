"""The results document's tables (train/report.py): per-episode intervals of the trained
variants with their seeds' runs pooled, the IQM over seeds in its own labelled columns, and the
paired tests against the controller each variant is built on and the best paper nominal."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium")
report = pytest.importorskip("train.report")
from rmp_gym.stats import bootstrap_mean_interval, mcnemar_exact, wilson_interval  # noqa: E402

STARTS = ["a", "b", "c", "d"]


def row(name, success, times, cost=(0, 0, 0, 0), starts=STARTS, per_episode=True):
    """A result row as ``train.evaluate.evaluate_controller`` writes it, on 4 episodes."""
    solved = [t for t in times if t is not None]
    r = {
        "controller": name,
        "episodes": len(success),
        "success_rate": float(np.mean(success)),
        "collision_rate": 0.0,
        "mean_time_to_goal": float(np.mean(solved)) if solved else None,
        "mean_cost": float(np.mean(cost)),
        "lyapunov_violations": 0,
        "mean_return": 1.0,
    }
    if per_episode:
        r["per_episode"] = {
            "success": [float(s) for s in success],
            "time_to_goal": list(times),
            "collision": [0.0] * len(success),
            "cost": [float(c) for c in cost],
            "return": [1.0] * len(success),
            "lyapunov_violations": [0.0] * len(success),
            "start": list(starts),
        }
    return r


def test_pooled_episodes_take_the_episode_as_unit():
    runs = [
        row("s0", [1, 1, 0, 1], [2.0, 3.0, None, 4.0], cost=[0, 1, 2, 3]),
        row("s1", [1, 0, 0, 1], [4.0, None, None, 6.0], cost=[1, 1, 2, 5]),
    ]
    p = report.pooled_episodes(runs)
    assert p["success_rate"] == 0.625
    assert p["success_rate_ci"] == pytest.approx(wilson_interval(2.5, 4))  # n = 4 episodes
    # time to goal: per episode over the runs that solved it, [3, 3, 5]; unsolved left out
    assert p["mean_time_to_goal"] == pytest.approx(11 / 3)
    assert p["mean_time_to_goal_ci"] == pytest.approx(bootstrap_mean_interval([3.0, 3.0, 5.0]))
    assert p["mean_cost"] == pytest.approx(15 / 8)
    with pytest.raises(ValueError, match="same evaluation episodes"):
        report.pooled_episodes([runs[0], row("s2", [1] * 4, [1.0] * 4, starts=list("wxyz"))])
    old = report.pooled_episodes(
        [row("s0", [1, 0, 0, 1], [1.0, None, None, 2.0], per_episode=False)]
    )
    assert old["success_rate_ci"] == pytest.approx(wilson_interval(2, 4))
    assert old["mean_time_to_goal"] is None


def test_seed_table_labels_the_iqm_columns_apart():
    runs = [row(f"s{i}", [1, 1, 0, 1], [2.0 + i, 3.0, None, 4.0]) for i in range(3)]
    lines = report.seed_table({"ppo": report.summarize_runs(runs)})
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    assert head[-2:] == ["success: IQM over seeds", "time to goal (s): IQM over seeds"]
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert len(cells) == len(head) and cells[1] == "3"
    lo, hi = wilson_interval(3, 4)
    assert cells[2] == f"0.75 [{lo:.3g}, {hi:.3g}]"  # per episode: 4 episodes, not 12 runs


def test_best_nominal_and_built_on():
    baselines = [
        row("gds", [1, 1, 0, 0], [5.0, 5.0, None, None]),
        row("spiral", [1, 1, 1, 0], [9.0, 9.0, 9.0, None]),
        row("sinusoidal", [1, 1, 1, 0], [8.0, 8.0, 8.0, None]),
        row("qp-clf-slack", [1, 1, 1, 1], [1.0] * 4),  # not a paper nominal
    ]
    assert report.best_nominal(baselines)["controller"] == "sinusoidal"  # tie: faster
    assert report.best_nominal([]) is None
    assert report.built_on("rmp_gym/ClutteredGoalReaching2D-v0", "projected") == "path-steer"
    assert report.built_on("rmp_gym/GoalReaching2D-v0", "projected") == "potential"
    assert report.built_on("rmp_gym/GoalReaching2D-v0", "residual") == "gds"
    # the unfiltered variant keeps its config's nominal: the spiral in the crowd
    assert report.built_on("rmp_gym/MultiRobotCrowd-v0", "unfiltered") == "spiral"
    assert report.built_on("rmp_gym/GoalReaching2D-v0", "unfiltered") == "potential"


def test_paired_section_pairs_each_variant_with_its_base_and_the_best_nominal():
    baselines = [
        row("potential", [1, 0, 0, 1], [3.0, None, None, 3.5]),
        row("sinusoidal", [1, 1, 0, 1], [2.5, 4.0, None, 3.0]),
        row("gds", [0, 0, 0, 1], [None, None, None, 9.0]),
    ]
    runs = {
        "projected": row("ppo", [1, 1, 1, 1], [2.0, 3.0, 4.0, 2.0]),
        "residual": row("res", [1, 1, 1, 0], [1.0, 1.5, 2.0, None], per_episode=True),
    }
    lines = report.paired_section("rmp_gym/GoalReaching2D-v0", runs, baselines)
    body = [line for line in lines[2].splitlines()[2:]]
    pairs = [tuple(c.strip() for c in line.strip("|").split("|")[:2]) for line in body]
    assert pairs == [
        ("projected (seed 0)", "potential"),
        ("projected (seed 0)", "sinusoidal"),
        ("residual (seed 0)", "gds"),
        ("residual (seed 0)", "sinusoidal"),
    ]
    first = [c.strip() for c in body[0].strip("|").split("|")]
    ref = mcnemar_exact([1, 1, 1, 1], [1, 0, 0, 1])
    assert first[2:6] == ["4", "2", "0", f"{ref['p_value']:.3g}"]
    assert report.paired_section("rmp_gym/GoalReaching2D-v0", {}, baselines) == []


def test_env_section_end_to_end(tmp_path):
    """A study folder whose 'trained' seed-0 run is a stand-in (the spiral nominal's row) and
    whose baselines are two paper nominals, each evaluated on the same 3 episodes: the
    section's variant row carries its per-episode interval and the paired tests name the
    variant's base (potential) and the best nominal."""
    import json

    from train.evaluate import evaluate_controller
    from train.study import Job, eval_path, run_name

    env_id, seed, episodes = "rmp_gym/GoalReaching2D-v0", 11, 3
    run = tmp_path / run_name(env_id, "projected", 0)
    run.mkdir()
    (run / "agent.json").write_text("{}")
    jobs = [(Job("eval", env_id, run.name, 0), "spiral")]
    jobs += [(Job("eval", env_id, c, 0), c) for c in ("potential", "sinusoidal")]
    rows = {}
    for job, name in jobs:
        rows[name] = {**evaluate_controller(name, env_id, episodes, seed), "controller": job.name}
        eval_path(tmp_path, job).parent.mkdir(exist_ok=True)
        eval_path(tmp_path, job).write_text(json.dumps(rows[name]))
    text = "\n".join(report.env_section(tmp_path, tmp_path, env_id, ["projected"], 1, episodes))
    k = round(rows["spiral"]["success_rate"] * episodes)
    lo, hi = wilson_interval(k, episodes)
    assert f"| ppo (projected, RMPflow-CLF) | 1 | {k / episodes:.3g} [{lo:.3g}, {hi:.3g}] |" in text
    best = report.best_nominal([rows["potential"], rows["sinusoidal"]])["controller"]
    for target in {"potential", best}:
        assert f"| projected (seed 0) | {target} | {episodes} |" in text
