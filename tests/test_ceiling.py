"""The certified ceiling (``benchmarks.ceiling``): the sublevel-set upper bound against layouts
whose answer is known and against the tree's own potential, the search's rescues replayed
through a fresh env with the certificate kept, and the command end to end."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import rmp_gym  # noqa: F401
from benchmarks import ceiling, sublevel
from benchmarks.ceiling import CLUTTERED, CROWD, Episode
from rmp_gym.stats import wilson_interval

STEPS = 1200


def cluttered_episode(layout, start, goal, velocity=(0.0, 0.0)):
    """A one-instance cluttered env reset to a hand-made episode: ``(task, Episode)``."""
    env = gym.make_vec(CLUTTERED, num_envs=1, vectorization_mode="vector_entry_point")
    options = {
        "obstacles": np.asarray(layout, float),
        "start": np.asarray(start, float),
        "start_velocity": np.asarray(velocity, float),
        "goal": np.asarray(goal, float),
    }
    _, info = env.reset(options=options)
    return env.unwrapped.core.task, Episode(0, options, float(info["lyapunov"][0]), "")


#: ten discs of radius 0.45 on the line x = 0, 0.1 apart and 0.05 from the walls at y = ±5:
#: the arena split in two halves joined only through gaps where the barriers of both sides
#: add up (a high pass of Φ)
FENCE = [(0.0, y, 0.45) for y in np.arange(-4.5, 4.6, 1.0)]
#: the same discs along the bottom wall, out of the way
OPEN = [(x, -4.4, 0.45) for x in np.arange(-4.5, 4.6, 1.0)]


def fence_pass(task) -> float:
    """The lowest Φ on the fence's line x = 0 outside the discs (sampled finely): every way
    from one half to the other crosses it."""
    phi, _ = sublevel.cluttered_potential(task, 0)
    y = np.linspace(-4.999, 4.999, 200_001)
    line = np.stack([np.zeros_like(y), y], axis=1)
    free = task.layout_clearance(task.obstacles, line[None])[0] > 0
    return float(phi.at(line[free]).min())


def test_a_goal_behind_a_high_pass_is_impossible_and_an_open_one_possible():
    task, episode = cluttered_episode(FENCE, (-3.0, 0.5), (3.0, 0.5))
    assert episode.v0 < fence_pass(task)  # at rest the start's V is below the pass
    possible, cell = ceiling.upper_bound(CLUTTERED, task, episode, STEPS)
    assert not possible and cell in sublevel.CELLS
    task, episode = cluttered_episode(OPEN, (-3.0, 0.5), (3.0, 0.5))
    assert ceiling.upper_bound(CLUTTERED, task, episode, STEPS) == (True, sublevel.CELLS[-1])


def test_the_pass_level_bounds_the_fence_pass_from_below():
    """The bisected pass lies below the fence's true lowest pass, far above V₀ (the bound is
    loosest in gaps as narrow as these 0.1 m, a third of the sampled layouts' least); an open
    layout's pass is no higher than the start's own Φ (Φ falls towards the goal)."""
    task, episode = cluttered_episode(FENCE, (-3.0, 0.5), (3.0, 0.5))
    height = fence_pass(task)
    found = ceiling.pass_height(task, episode)
    assert max(0.3 * height, 10 * episode.v0) < found <= height
    task, episode = cluttered_episode(OPEN, (-3.0, 0.5), (3.0, 0.5))
    phi, _ = sublevel.cluttered_potential(task, 0)
    assert ceiling.pass_height(task, episode) <= phi.at(np.array([[-3.0, 0.5]]))[0] * (1 + 1e-9)


def test_the_start_velocity_counts_in_the_level():
    """Fast enough at the start, V₀ (kinetic part included) lies above the pass: the goal is
    no longer provably out of reach."""
    task, episode = cluttered_episode(FENCE, (-3.0, 0.5), (3.0, 0.5))
    height = fence_pass(task)
    speed = np.sqrt(2.0 * height)  # ½ w ‖ż‖² ≥ the pass, w ≥ w_l = 1
    task, fast = cluttered_episode(FENCE, (-3.0, 0.5), (3.0, 0.5), (0.0, speed))
    phi, _ = sublevel.cluttered_potential(task, 0)
    assert phi.at(np.array([[-3.0, 0.5]]))[0] < height < fast.v0
    assert ceiling.upper_bound(CLUTTERED, task, fast, STEPS)[0]


def test_the_upper_bound_is_sound_along_a_path_below_the_level():
    """A polyline on which Φ stays below the level, through the fence's gap at y = 0 (0.1 m
    wide): the bound must call the goal at its end reachable on every grid."""
    task, episode = cluttered_episode(FENCE, (-3.0, 0.5), (3.0, 0.5))
    phi, box = sublevel.cluttered_potential(task, 0)
    path = np.concatenate(
        [np.linspace([-3.0, 0.5], [0.0, 0.0], 3000), np.linspace([0.0, 0.0], [3.0, 0.5], 3000)]
    )
    assert (task.layout_clearance(task.obstacles, path[None])[0] > 0).all()
    level = 1.001 * phi.at(path).max()
    for cell in sublevel.CELLS:
        assert sublevel.reachable_at(phi, level, path[0], path[-1], 0.1, box, cell)


def test_the_cell_bound_lies_below_phi_everywhere_in_the_cell():
    """Random layouts and cells: the bound is below Φ at random free points of the cell, and
    at the cell's centre with zero width it is Φ itself (the tree's potential, V at rest)."""
    env = gym.make_vec(CLUTTERED, num_envs=4, vectorization_mode="vector_entry_point")
    env.reset(seed=11)
    task = env.unwrapped.core.task
    rng = np.random.default_rng(0)
    for i in range(4):
        phi, _ = sublevel.cluttered_potential(task, i)
        for half in (0.01, 0.04, 0.2):
            centres = rng.uniform(-4.8, 4.8, (400, 2))
            bound, blocked = phi.cell_bound(centres, np.full(2, half))
            points = centres + rng.uniform(-half, half, (400, 2))
            free = task.layout_clearance(task.obstacles[i : i + 1], points[None])[0] > 0
            assert not (blocked & free).any()
            assert np.all(bound[free] <= phi.at(points[free]) * (1 + 1e-12))
        q = rng.uniform(-4.8, 4.8, (500, 2))
        q = q[task.layout_clearance(task.obstacles[i : i + 1], q[None])[0] > 0]
        V = task.tree.take(np.full(len(q), i)).lyapunov(q, np.zeros_like(q))
        np.testing.assert_allclose(phi.at(q), V, rtol=1e-12)


def test_the_crowd_relaxation_lies_below_the_team_potential():
    """Σ_i Φ_i(p_i) ≤ Φ(q) (the pairs' barriers dropped), equal up to them."""
    env = gym.make_vec(CROWD, num_envs=6, vectorization_mode="vector_entry_point")
    env.reset(seed=3)
    core = env.unwrapped.core
    task, rng = core.task, np.random.default_rng(1)
    for i in range(6):
        q = core.start_state[0][i : i + 1] + rng.normal(0, 0.3, (1, 16))
        pos = task.positions(q)[0]
        total = sum(sublevel.robot_potential(task, i, r).at(pos[r : r + 1])[0] for r in range(8))
        V = task.tree.take(np.array([i])).lyapunov(q, np.zeros_like(q))[0]
        assert total <= V * (1 + 1e-12)
        assert total > 0.99 * V  # the pairs' barriers are small at these spacings


def test_the_level_compounds_the_tolerance():
    assert sublevel.level(0.0, 0) == 0.0
    assert sublevel.level(10.0, 1) == pytest.approx(10.0 + 1e-9 * 11.0, rel=1e-15)
    assert sublevel.level(10.0, 1200) >= 10.0 + 1200 * 1e-9 * 10.0


def test_a_rescue_replays_through_a_fresh_env_with_the_certificate_kept():
    """Episode 0 of seed 5 (six episodes): path-steer fails it, a held bias over path-steer
    rescues it; its actions, replayed open loop in a fresh env, succeed with no V rise and
    no collision."""
    drawn, _, env = ceiling.draw_episodes(CLUTTERED, 6, 5)
    env.close()
    episode = drawn[0]
    replayer = ceiling.Replayer(CLUTTERED)
    rescue, used = ceiling.search(replayer, episode, budget=33, batch=33, seed=0)
    replayer.close()
    assert rescue is not None and rescue.stage == "path-steer-variants" and used == 33
    assert rescue.label != "zero action" and "for" in rescue.label  # a held bias
    out = ceiling.replay(CLUTTERED, rescue, episode.options)
    assert out.success[0] and out.rises[0] == 0 and not out.collision[0]
    assert len(out.actions) <= STEPS
    zero = ceiling.Replayer(CLUTTERED)  # the same episode with path-steer's zero action fails
    base = zero.run(rescue.kwargs, episode.options, lambda obs, step: np.zeros((1, 2)), 1)
    zero.close()
    assert not base.success[0]


def test_the_stages_come_in_order_with_actions_in_the_box():
    """The search generator's batches, fed made-up outcomes: the four stages in order, every
    plan's actions in [−1, 1]."""
    drawn, _, env = ceiling.draw_episodes(CLUTTERED, 2, 1)
    env.close()
    gen = ceiling.stages(CLUTTERED, drawn[0], 8, 100, 20.0, np.random.default_rng(0))
    seen, outcome = [], None
    obs = np.zeros((40, 15), dtype=np.float32)
    for _ in range(len(ceiling.VARIANTS[CLUTTERED]) + 5):
        stage, kwargs, make, n, labels = gen.send(outcome)
        assert labels is None or len(labels) == n
        policy = make(n)
        acts = np.stack([policy(obs[:n], k) for k in (0, 30, 99)])
        assert acts.shape[1:] == (n, 2) and np.abs(acts).max() <= 1.0
        seen.append(stage)
        r = np.random.default_rng(len(seen)).normal(size=n)
        outcome = ceiling.Outcome(r > 0, r, np.zeros(n), np.zeros(n, bool), acts)
    order = [s for i, s in enumerate(seen) if i == 0 or seen[i - 1] != s]
    assert order == list(ceiling.STAGES)


@pytest.mark.parametrize("env_id", [CLUTTERED, CROWD])
def test_the_command_end_to_end(tmp_path, env_id):
    out = tmp_path / "ceiling.json"
    ceiling.main(
        ["--env", env_id, "--episodes", "2", "--seed", "3", "--budget", "3", "--batch", "3"]
        + ["--json", str(out), "--md", str(tmp_path / "ceiling.md")]
    )
    result = json.loads(out.read_text())
    rows, s = result["per_episode"], result["summary"]
    assert len(rows) == 2 and s["contradictions"] == 0
    for r in rows:
        assert r["lower"] >= r["path_steer"] and (r["upper"] or not r["lower"])
        assert r["rollouts"] <= 3 and (r["rollouts"] == 0) == (r["path_steer"] or not r["upper"])
    k = sum(r["lower"] for r in rows)
    assert s["lower"]["count"] == k and s["lower"]["ci"] == list(wilson_interval(k, 2))
    assert s["rescued"] == sum(r["lower"] and not r["path_steer"] for r in rows)
    assert "certified lower bound" in (tmp_path / "ceiling.md").read_text()


def test_the_report_sets_the_ceiling_beside_the_controllers(tmp_path):
    """``train.report.ceiling_section`` reads the study's ceiling JSON: the bounds' table, and
    each row's gap to the lower bound (and, uncertified, its excess over the upper bound)."""
    from train.report import ceiling_section

    result = {"first": 4, "budget": {"rollouts_per_failed_episode": 8}}
    result["summary"] = {
        "episodes": 4,
        "rescued": 1,
        "impossible": 1,
        "searched": 2,
        "rollouts": 12,
        "contradictions": 0,
        "rescued_by_stage": {s: int(s == "cem") for s in ceiling.STAGES},
    }
    for key, k in (("path_steer", 2), ("lower", 3), ("upper", 3)):
        result["summary"][key] = {"count": k, "rate": k / 4, "ci": list(wilson_interval(k, 4))}
    (tmp_path / "ceiling").mkdir()
    (tmp_path / "ceiling" / "ClutteredGoalReaching2D.json").write_text(json.dumps(result))
    rows = [
        {
            "controller": "potential",
            "projection": True,
            "success_rate": 0.5,
            "success_rate_ci": [0.15, 0.85],
        },
        {
            "controller": "qp-clf",
            "projection": False,
            "success_rate": 1.0,
            "success_rate_ci": [0.51, 1.0],
        },
    ]
    text = "\n".join(ceiling_section(tmp_path, CLUTTERED, {}, rows))
    assert "| potential | yes | 0.5 [0.15, 0.85] | +0.25 | – |" in text
    assert "| qp-clf | no | 1 [0.51, 1] | -0.25 | +0.25 |" in text
    assert "0.75 [" in text and "first 4 of these episodes" in text
    assert ceiling_section(tmp_path, CROWD, {}, rows) == []


def test_the_study_step_writes_the_ceiling_once(tmp_path):
    """``train.study.run_ceilings`` writes the ceiling of each hard preset among its envs, on
    the evaluation's episodes, and leaves an existing one as it is (a resumed study)."""
    from train.study import run_ceilings

    run_ceilings(tmp_path, ["rmp_gym/GoalReaching2D-v0", CLUTTERED], 2, 3, 2)
    path = tmp_path / "ceiling" / "ClutteredGoalReaching2D.json"
    result = json.loads(path.read_text())
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]
    assert (result["episodes"], result["seed"], result["first"]) == (2, 3, 2)
    assert result["budget"]["rollouts_per_failed_episode"] == 2
    path.write_text("{}")
    run_ceilings(tmp_path, [CLUTTERED], 2, 3, 2)
    assert path.read_text() == "{}"


def test_the_details_count_what_the_rescues_held():
    """``details`` tallies the rescuing keywords (only where they differ from path-steer's),
    the held bias's parts, V₀ over the failures and the passes' margins below ``v_max``."""
    base = dict(ceiling.PATH_STEER[CLUTTERED])
    wide = dict(base, path_clearance=0.5)
    rows = [
        {"path_steer": True, "lower": True, "v0": 1.0},
        {"path_steer": False, "lower": False, "v0": 4.0, "pass": 9.0, "v_max": 10.0},
        {"path_steer": False, "lower": True, "v0": 2.0, "pass": 18.0, "v_max": 20.0}
        | {"stage": "path-steer-variants", "rescue": "90° ×1 for 4 s", "rescue_env": wide},
        {"path_steer": False, "lower": True, "v0": 3.0, "pass": 0.0, "v_max": 5.0}
        | {"stage": "random-shooting", "rescue": None, "rescue_env": base},
    ]
    text = ceiling.details({"env": CLUTTERED, "per_episode": rows})
    assert "Rescued: 2 of the 3 episodes" in text
    assert "env keywords: path_clearance=0.5: 1, path-steer's: 1" in text
    assert "held pattern: 90°: 1, random-shooting: 1" in text
    assert "held magnitude: 1: 1, –: 1" in text and "held for (s): 4: 1, –: 1" in text
    assert "V₀: 1 to 4; of the failures: 2 to 4" in text
    # margins 1, 2, 5 of v_max 10, 20, 5: median 2 (10 %), most 5 (100 %)
    assert "median 2 (10 %), least 1, most 5 (100 %)" in text
