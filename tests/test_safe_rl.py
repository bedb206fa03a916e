"""The safe-RL baselines and bookkeeping: the Lagrange multiplier's dual ascent, the CBF
filter, QP backends that agree, safety totals over all of training, and the Ray study."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("qpsolvers")

from stable_baselines3.common.vec_env import VecEnv  # noqa: E402

from rmp_gym.cbf import CbfFilterTree  # noqa: E402
from rmp_gym.qp import QP_SOLVERS, solve_qp  # noqa: E402
from rmp_gym.tasks import GoalReaching2D, MultiRobotGoalReaching  # noqa: E402
from train import ppo  # noqa: E402
from train.safety import LagrangianReward  # noqa: E402

SMOKE = "train/configs/smoke.toml"


class CostStream(VecEnv):
    """A stand-in VecEnv whose steps cost ``cost`` each and whose episodes last 4 steps."""

    def __init__(self, cost: float, n: int = 2):
        import gymnasium as gym

        box = gym.spaces.Box(-1, 1, (1,), np.float32)
        super().__init__(n, box, box)
        self.cost, self.t = cost, 0

    def reset(self):
        return np.zeros((self.num_envs, 1), np.float32)

    def step_async(self, actions):
        pass

    def step_wait(self):
        self.t += 1
        done = np.full(self.num_envs, self.t % 4 == 0)
        infos = [{"cost": self.cost} for _ in range(self.num_envs)]
        return self.reset(), np.ones(self.num_envs), done, infos

    def close(self):
        pass

    def get_attr(self, name, indices=None):
        return [None] * self.num_envs

    def set_attr(self, name, value, indices=None):
        pass

    def env_method(self, name, *args, indices=None, **kwargs):
        return [None] * self.num_envs

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs


def run_stream(cost: float, limit: float, multiplier: float, rollouts: int = 5):
    env = LagrangianReward(CostStream(cost), cost_limit=limit, lr=0.1, multiplier=multiplier)
    env.reset()
    history, rewards = [env.multiplier], None
    for _ in range(rollouts):
        for _ in range(8):
            env.step_async(np.zeros((2, 1)))
            _, rewards, _, _ = env.step_wait()
        history.append(env.update())
    return np.array(history), rewards, env


def test_multiplier_rises_above_the_cost_limit_and_falls_below_it():
    # episodes of 4 steps costing 1 each: episode cost 4
    rising, rewards, env = run_stream(cost=1.0, limit=2.0, multiplier=0.0)
    assert np.all(np.diff(rising) > 0)
    np.testing.assert_allclose(np.diff(rising), 0.1 * (4.0 - 2.0))  # lr · (J_c − d)
    np.testing.assert_allclose(rewards, 1.0 - rising[-2] * 1.0)  # reward − λ·cost
    falling, _, _ = run_stream(cost=0.25, limit=2.0, multiplier=0.5, rollouts=7)
    assert np.all(np.diff(falling[:4]) < 0) and falling[-1] == 0.0  # projected onto λ ≥ 0


def test_without_finished_episodes_the_multiplier_stays():
    env = LagrangianReward(CostStream(1.0), cost_limit=0.0, multiplier=0.3)
    assert env.update() == 0.3


def smoke_run(tmp_path, variant: str, name: str = "run", **lagrangian):
    cfg = tomllib.loads(open(SMOKE).read())
    cfg["lagrangian"] = lagrangian
    out = tmp_path / f"{variant}_{name}"
    ppo.train(cfg, seed=1, out=out, variant=variant, progress_bar=False)
    log = [json.loads(line) for line in (out / "training_safety.jsonl").read_text().splitlines()]
    return out, log


def test_lagrangian_run_moves_the_multiplier_with_the_cost(tmp_path):
    _, log = smoke_run(tmp_path, "lagrangian", "loose", cost_limit=1e6, lr=1e-4, multiplier=1.0)
    lam = [e["lagrange_multiplier"] for e in log]
    assert lam[-1] < 1.0  # far below the limit: λ falls
    _, log = smoke_run(tmp_path, "lagrangian", "tight", cost_limit=0.0, lr=0.1, multiplier=0.0)
    lam = [e["lagrange_multiplier"] for e in log]
    assert log[-1]["cost"] > 0 and lam[-1] > 0  # cost above a zero limit: λ rises


def test_training_counts_safety_over_every_step(tmp_path):
    out, log = smoke_run(tmp_path, "projected")
    assert log[-1]["steps"] >= 2048
    assert log[-1]["collisions"] == 0 and log[-1]["v_rises"] == 0  # the certificate, in training
    assert [e["timesteps"] for e in log] == sorted(e["timesteps"] for e in log)
    _, log = smoke_run(tmp_path, "unfiltered")
    assert log[-1]["v_rises"] > 0  # no damping, no projection: V rises, and is counted


@pytest.mark.parametrize("make", [GoalReaching2D, lambda **k: MultiRobotGoalReaching(**k)])
def test_cbf_filter_keeps_the_nominal_where_safe_and_every_row_otherwise(make):
    rng = np.random.default_rng(0)
    task = make(batch=64, projection=False)
    q, qd = task.sample(rng, 64)[:2]
    qd = qd + rng.normal(0, 3.0, qd.shape)  # fast, in every direction: some rows bind
    cbf = CbfFilterTree(task.tree)
    acts = {"goal": rng.uniform(-1, 1, (64, task.num_goals, 2))}
    ev, nominal = cbf.evaluate(q, qd, 0.0, acts), task.tree.evaluate(q, qd, 0.0, acts).a
    G, h = cbf.constraints(q, qd)
    safe = np.all(np.einsum("bcn,bn->bc", G, nominal) <= h, axis=1)
    assert safe.any() and (~safe).any()
    np.testing.assert_array_equal(ev.a[safe], nominal[safe])
    filtered = ~safe & ~ev.infeasible
    slack = h[filtered] - np.einsum("bcn,bn->bc", G[filtered], ev.a[filtered])
    assert np.all(slack >= -1e-6 * (1 + np.abs(h[filtered])))


@pytest.mark.parametrize("solver", QP_SOLVERS[1:])
def test_qp_backends_agree_on_random_feasible_instances(solver):
    rng = np.random.default_rng(1)
    for _ in range(20):
        n, C = rng.integers(2, 6), rng.integers(1, 8)
        L = rng.normal(size=(n, n))
        P, q = L @ L.T + n * np.eye(n), rng.normal(size=n)
        G, x0 = rng.normal(size=(C, n)), rng.normal(size=n)
        h = G @ x0 + rng.uniform(0, 1, C)  # x0 is feasible
        ref, other = solve_qp(P, q, G, h, "daqp"), solve_qp(P, q, G, h, solver)
        np.testing.assert_allclose(other, ref, atol=1e-5)
    assert solve_qp(np.eye(1), np.zeros(1), np.array([[1.0], [-1.0]]), -np.ones(2), solver) is None


def test_ray_study_runs_resumes_and_writes_the_results(tmp_path, capsys):
    pytest.importorskip("ray")
    import ray

    from train import study

    args = [
        "--out",
        str(tmp_path / "study"),
        "--doc",
        str(tmp_path / "results.md"),
        "--seeds",
        "1",
        "--envs",
        "GoalReaching2D",
        "--variants",
        "projected,residual",
        "--timesteps",
        "1024",
        "--episodes",
        "3",
    ]
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        study.main(args)
        doc = (tmp_path / "results.md").read_text()
        assert "GoalReaching2D" in doc and "ppo-residual" in doc and "cbf-filter" in doc
        assert "QP backends" in doc
        row = json.loads(
            (tmp_path / "study" / "eval" / "GoalReaching2D_potential_s0.json").read_text()
        )
        assert len(row["success_rate_ci"]) == 2
        capsys.readouterr()
        study.main(args)  # everything is done: nothing runs again
        out = capsys.readouterr().out
        assert "jobs already done" in out and "[1/" not in out
    finally:
        ray.shutdown()


def test_study_plan_trains_every_variant_and_compares_path_steer_where_it_applies():
    """Every env trains every variant asked for (a train.marl config, recognised by its
    ``num_teams``, included); path-steer is evaluated where it has settings."""
    from train import study
    from train.ppo import load_config

    envs = ["rmp_gym/GoalReaching2D-v0", "rmp_gym/MultiRobotCrowd-v0"]
    trains, evals = study.plan(envs, ["projected", "residual"], 2)
    trained = {(j.env_id, j.name, j.seed) for j in trains}
    assert trained == {(e, v, s) for e in envs for v in ("projected", "residual") for s in (0, 1)}
    evaluated = {(j.env_id, j.name, j.filtered) for j in evals}
    assert ("rmp_gym/MultiRobotCrowd-v0", "MultiRobotCrowd_residual_s1", True) in evaluated
    assert ("rmp_gym/MultiRobotCrowd-v0", "path-steer", False) in evaluated
    assert ("rmp_gym/GoalReaching2D-v0", "path-steer", False) not in evaluated
    assert "num_teams" in load_config(study.CONFIGS / "crowd_decentralized.toml")
    assert "num_teams" not in load_config(study.CONFIGS / "cluttered.toml")


def test_results_embed_the_generalization_tables_one_level_down(tmp_path):
    from train.report import generalization_section

    assert generalization_section(tmp_path / "missing.md") == []
    source = tmp_path / "generalization.md"
    source.write_text("# Title\n\nintro\n\n## N = 4\n\n| a |\n|---|\n| 1 |\n")
    lines = generalization_section(source)
    assert lines[0].startswith("## One decentralized policy")
    assert "### N = 4" in lines and "# Title" not in lines and "| 1 |" in lines


def test_the_report_reads_every_seeds_evaluation_as_the_study_names_it(tmp_path):
    """The across-seeds rows come from each seed's own evaluation file (the study labels an
    evaluation with its run's seed)."""
    from train import study
    from train.report import load_rows, run_evals

    env_id = "rmp_gym/GoalReaching2D-v0"
    trains, evals = study.plan([env_id], ["projected"], 3)
    for job in evals:
        if job.name.endswith(tuple(f"_s{s}" for s in range(3))) and not job.filtered:
            path = study.eval_path(tmp_path, job)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"controller": job.name, "seed": job.seed}))
    trained = [(s, tmp_path / study.run_name(env_id, "projected", s)) for s in range(3)]
    rows = load_rows(tmp_path, run_evals(env_id, trained))
    assert sorted(r["seed"] for r in rows) == [0, 1, 2]


def test_ship_takes_seed_0_or_else_the_lowest_seed_with_a_model(tmp_path, monkeypatch):
    import agents
    from train import study

    env_id = "rmp_gym/MultiRobotCrowd-v0"
    out, shipped = tmp_path / "runs", tmp_path / "pretrained"
    monkeypatch.setattr(agents, "pretrained_path", lambda e, v: shipped / v)
    for variant, seeds in (("projected", (0, 1)), ("unfiltered", (1, 2)), ("residual", ())):
        for s in seeds:
            run = out / study.run_name(env_id, variant, s)
            run.mkdir(parents=True)
            for name in ("model.zip", "vecnormalize.pkl", "agent.json"):
                (run / name).write_text(f"seed {s}")
        (out / study.run_name(env_id, variant, 0)).mkdir(parents=True, exist_ok=True)
    study.ship(out, [env_id], ["projected", "unfiltered", "residual"], seeds=3)
    assert (shipped / "projected" / "model.zip").read_text() == "seed 0"
    assert (shipped / "unfiltered" / "agent.json").read_text() == "seed 1"
    assert not (shipped / "residual").exists()


def test_the_wall_clock_line_sums_each_variants_seeds():
    from train.report import wall_clock_line

    speed = [
        ("GoalReaching2D_projected_s0", 10, 60.0, 1.0, None, None),
        ("GoalReaching2D_projected_s1", 10, 120.0, 1.0, None, None),
        ("GoalReaching2D_residual_s0", 10, None, None, "diverged", None),
        ("GoalReaching2D_residual_s1", 10, 30.0, 1.0, None, None),
    ]
    line = wall_clock_line(speed, ["projected", "residual"], "rmp_gym/GoalReaching2D-v0")
    assert "projected 3.0 min (2 runs), residual 0.5 min (1 run)." in line
    assert "No run" in wall_clock_line(speed[2:3], ["residual"], "rmp_gym/GoalReaching2D-v0")


def test_a_run_that_diverged_without_a_checkpoint_is_not_evaluated(tmp_path):
    from train import study

    env_id = "rmp_gym/MultiRobotCrowd-v0"
    trains, evals = study.plan([env_id], ["unfiltered"], 2)
    (tmp_path / study.run_name(env_id, "unfiltered", 0)).mkdir()
    (tmp_path / study.run_name(env_id, "unfiltered", 0) / "DIVERGED").write_text("NaN\n")
    names = {j.name for j in study.evaluable(evals, tmp_path)}
    assert study.run_name(env_id, "unfiltered", 0) not in names
    assert {study.run_name(env_id, "unfiltered", 1), "gds", "path-steer"} <= names


def test_a_run_note_is_one_table_cell():
    from train.report import run_note

    note = run_note("ValueError: invalid values:\ntensor([nan])", "decentralized")
    assert note == "diverged: ValueError: invalid values:; robot-steps (one per robot and env step)"
    assert run_note(None, None) == ""
