"""The evaluation suite (dynarm/task/suite.yaml) and the reading options: determinism, the
geometry each set promises, and the task options of the reachable reading."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from fixtures import FIXTURE_RUNS

from dynarm import arm
from dynarm.config import ConfigError, apply_overrides, load_task_config, migrate
from dynarm.readings import READINGS, task_overrides
from dynarm.task import rewards
from dynarm.task.scenarios import make_scenarios
from dynarm.task.suite import TARGET_CLEARANCE, get_set, load_suite, set_names
from dynarm.task.targets import clear_of_cylinders, wide_targets

torch.set_num_threads(1)
CFG = load_task_config("DynArmEnv2")
N = 100  # scenarios checked per set


@pytest.fixture(scope="module", params=set_names())
def scenario_set(request):
    return get_set(request.param, CFG)


def test_same_set_and_index_give_the_same_scenario_alone_or_in_a_batch(scenario_set):
    batch = scenario_set(range(10))
    again = get_set(scenario_set.name, copy.deepcopy(CFG))(range(10))
    for k in batch:
        assert torch.equal(batch[k], again[k])
        assert torch.equal(scenario_set([7])[k][0], batch[k][7])
    assert scenario_set.digest == get_set(scenario_set.name, CFG).digest


def test_the_digest_changes_with_any_parameter(scenario_set):
    changed = copy.deepcopy(scenario_set)
    changed.params["seed"] += 1
    assert changed.digest != scenario_set.digest
    about = copy.deepcopy(scenario_set)
    about.params["about"] = "reworded"
    assert about.digest == scenario_set.digest  # the description is not a parameter


def test_paper_set_is_the_tasks_own_evaluation():
    ours = get_set("paper", CFG)(range(50))
    today = make_scenarios(CFG, range(50))
    for k in today:
        assert torch.equal(ours[k], today[k])


def test_every_scenario_is_valid_the_arm_clear_and_the_target_free(scenario_set):
    from dynarm.task.geometry import start_clearance

    sc = scenario_set(range(N))
    assert (start_clearance(sc["q0"], sc["obstacle_pos"], CFG) >= CFG["start"]["min_clearance"]).all()
    if scenario_set.params["kind"] == "paper":
        # the paper's own scenes promise a clear start (above) and draws inside their ranges, not a free target
        p = scenario_set.params
        off = (sc["obstacle_pos"][..., :2] - torch.tensor(CFG["obstacles"]["centres"], dtype=torch.float64)[None, :, :2]).abs()
        assert (off <= p["obstacle_offset"] + 1e-9).all() and off.max() > 0.5 * p["obstacle_offset"]
        speed = sc["obstacle_vel"][..., :2].norm(dim=-1)
        assert ((speed >= p["speed"][0] - 1e-9) & (speed <= p["speed"][1] + 1e-9)).all()
        dt = (sc["target"] - torch.tensor(scenario_set.nominal_target, dtype=torch.float64)).abs()
        assert (dt <= torch.tensor(p["target_half_range"], dtype=torch.float64) + 1e-9).all()
        q = (sc["q0"] - torch.tensor(scenario_set.starts[p["start"]], dtype=torch.float64)).abs()
        assert (q <= p["start_half_range"] + 1e-9).all() and q.max() > 0.5 * p["start_half_range"]
        return
    assert all(scenario_set._one(i)["valid"] for i in range(N))  # no fallback candidate used
    r = CFG["obstacles"]["radius"]
    pos, vel, target = sc["obstacle_pos"].numpy(), sc["obstacle_vel"].numpy(), sc["target"].numpy()
    for t in np.linspace(0, CFG["max_episode_steps"] * CFG["dt"], 41):
        d = np.linalg.norm(pos[..., :2] + vel[..., :2] * t - target[:, None, :2], axis=-1)
        assert (d >= r + TARGET_CLEARANCE - 1e-9).all()
    assert (np.linalg.norm(pos[:, 0, :2] - pos[:, 1, :2], axis=-1) >= 2 * r).all()


@pytest.mark.parametrize("name", ["crossing", "fast", "wide"])
def test_crossing_cylinders_cross_the_straight_path_at_the_promised_speed(name):
    s = get_set(name, CFG)
    sc = s(range(N))
    lo, hi = s.params["speed"]
    speed = sc["obstacle_vel"][..., :2].norm(dim=-1)
    assert ((speed >= lo - 1e-9) & (speed <= hi + 1e-9)).all()
    # the line of motion meets the segment from the (nominal) start tip to the target
    starts = {k: arm.ee_position(arm.forward_kinematics(torch.tensor(q, dtype=torch.float64)[None]))[0, :2].numpy()
              for k, q in load_suite()["starts"].items()}
    for i in range(N):
        target = sc["target"][i, :2].numpy()

        def both_cross(a, b=target):
            ok = []
            for j in range(2):
                p, v = sc["obstacle_pos"][i, j, :2].numpy(), sc["obstacle_vel"][i, j, :2].numpy()
                t, f = np.linalg.solve(np.stack([v, a - b], axis=1), a - p)  # p + v t = a + f (b - a)
                ok.append(t >= 0 and 0 <= f <= 1)
            return all(ok)

        assert any(both_cross(tip0) for tip0 in starts.values())  # from the start the scenario drew


def test_fast_is_faster_than_training_and_wide_is_wider():
    assert get_set("fast", CFG).params["speed"][0] > CFG["obstacles"]["train_speed_max"]
    wide = get_set("wide", CFG)(range(N))
    paper = get_set("paper", CFG)(range(N))
    assert wide["target"].std(0).min() > 2 * paper["target"][:, :2].std(0).max()
    assert (wide["q0"] - wide["q0"].mean(0)).abs().amax() > 0.2 > (paper["q0"] - paper["q0"].mean(0)).abs().amax()


def test_unknown_set_and_broken_suite_file_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown scenario set 'nope'; the suite has: paper"):
        get_set("nope", CFG)
    bad = tmp_path / "suite.yaml"
    bad.write_text("version: 1\nsets: [\n")
    with pytest.raises(ConfigError, match="not a readable suite file"):
        load_suite(bad)
    bad.write_text("version: 1\ntrials: 5\nstarts: {}\nnominal_target: [0, 0, 0]\nsets: {x: {kind: spiral}}\n")
    with pytest.raises(ConfigError, match="needs a kind"):
        load_suite(bad)


def test_evaluate_cli_refuses_an_unknown_set(capsys):
    from dynarm import evaluate

    assert evaluate.main([str(FIXTURE_RUNS / "DynArmEnv1-sac-improved-s0"), "--set", "nope"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: unknown scenario set")


# ---------------------------------------------------------------------------- the reading options
def test_bounded_r_avoid_is_the_paper_curve_rescaled_to_zero_at_d_b():
    d = torch.linspace(0, 0.5, 501, dtype=torch.float64)
    rho, d_b = 2.0, 0.2
    bounded = rewards.r_avoid(d, rho, d_b)
    paper = rewards.r_avoid(d, rho)
    assert bounded[0] == -1.0 and paper[0] == -1.0
    assert (bounded[d >= d_b] == 0).all() and (paper < 0).all()
    assert (bounded.diff() >= 0).all()  # never rewards coming closer
    near = (d > d_b - 0.0101) & (d < d_b)
    assert 0 < bounded[near].abs().max() < 0.04  # continuous at d_b (slope about 3.8 per m there)
    floor = 1 / (1 + d_b) ** rho
    inside = d < d_b
    torch.testing.assert_close(bounded[inside], (paper[inside] + floor) / (1 - floor))
    # a whole episode clear of the obstacles costs nothing, so never more than a collision
    cfg = apply_overrides(CFG, {"reward": {"avoid": "bounded"}})
    state = {"d_tar": torch.tensor([0.5]), "d_obs": torch.tensor([0.25]), "success": torch.tensor([False]),
             "collision": torch.tensor([False]), "qdot": torch.zeros(1, 6), "ee_prev": torch.zeros(1, 3),
             "ee_pos": torch.zeros(1, 3), "action": torch.zeros(1, 6)}
    assert float(rewards.terms(state, torch.tensor([0.5]), cfg["reward"])["R_avoid"][0]) == 0.0


def test_wide_targets_lie_in_the_box_clear_of_the_cylinders():
    cfg = apply_overrides(CFG, {"target": {"train_region": "wide"}})
    g = torch.Generator().manual_seed(0)
    k = 2000
    centres = torch.tensor(cfg["obstacles"]["centres"], dtype=torch.float64).expand(k, 2, 3)
    u = torch.rand(k, 16, 3, generator=g, dtype=torch.float64)
    t = wide_targets(u, centres, cfg)
    lo, hi = (torch.tensor(v, dtype=torch.float64) for v in cfg["target"]["wide_box"])
    assert ((t >= lo) & (t <= hi)).all()
    assert clear_of_cylinders(t[:, None], centres, cfg).all()
    # moving cylinders: the clearance counts from their whole training box
    reach = cfg["obstacles"]["radius"] + cfg["obstacles"]["box_half_width"] + cfg["target"]["wide_clearance"]
    low = t[:, 2] < centres[0, 0, 2] + cfg["obstacles"]["height"] / 2 + cfg["target"]["wide_clearance"]
    horizontal = (t[low, None, :2] - centres[low, :, :2]).norm(dim=-1)
    assert (horizontal >= reach - 1e-9).all()
    assert torch.equal(wide_targets(u, centres, cfg), t)


def test_reachable_reading_sets_the_options_and_the_env_uses_them():
    from dynarm.task import make_env
    from dynarm.task.geometry import start_clearance

    assert READINGS == ("paper", "reachable", "varied") and task_overrides("paper") == {}
    over = task_overrides("reachable")
    cfg = apply_overrides(load_task_config("DynArmEnv1"), over)
    assert cfg["reward"]["avoid"] == "bounded" and cfg["target"]["train_region"] == "wide"
    q_far = torch.tensor(cfg["start"]["q"], dtype=torch.float64)
    # farther from the cylinders and the table than the paper reading's start ...
    centres = torch.tensor(cfg["obstacles"]["centres"], dtype=torch.float64)[None]
    near = start_clearance(torch.tensor(CFG["start"]["q"])[None], centres, CFG)
    far = start_clearance(q_far[None], centres, cfg)
    assert far > 0.1 > 0.03 > near
    # ... and the straight path to the nominal target still passes within 0.15 m of a cylinder
    tip = arm.ee_position(arm.forward_kinematics(q_far[None]))[0]
    target = torch.tensor(cfg["target"]["nominal"], dtype=torch.float64)
    f = torch.linspace(0, 1, 201, dtype=torch.float64)[:, None]
    path = tip + f * (target - tip)
    gap = (path[:, None, :2] - centres[0, :, :2]).norm(dim=-1) - cfg["obstacles"]["radius"]
    assert gap.min() < 0.15
    env = make_env("DynArmEnv1", task_config=cfg)
    try:
        env.reset(seed=1)
        targets, starts = [], []
        for _ in range(20):
            env.reset()
            targets.append(env.target[0].clone())
            starts.append(env.agent.robot.get_qpos()[0].clone())
        targets, starts = torch.stack(targets), torch.stack(starts)
        lo, hi = (torch.tensor(v) for v in cfg["target"]["wide_box"])
        assert ((targets >= lo) & (targets <= hi)).all() and targets.std(0).min() > 0.05
        assert (starts.double() - q_far).abs().max() <= cfg["start"]["train_half_range"] + 1e-6
    finally:
        env.close()
    with pytest.raises(ConfigError, match="unknown reading"):
        task_overrides("nope")


def test_paper_reading_training_resets_are_unchanged_by_the_new_options():
    """The default keys draw nothing new: the paper reading's random stream is the old one."""
    from dynarm.task import make_env

    env = make_env("DynArmEnv1")
    try:
        env.reset(seed=5)
        expect_target = None
        g = torch.Generator().manual_seed(5)
        # the first reset draws the start candidates, then the target (see env._initialize_episode)
        _ = 2 * torch.rand(1, 16, 6, generator=g, dtype=torch.float64) - 1
        u = (2 * torch.rand(1, 3, generator=g, dtype=torch.float64) - 1).float()
        expect_target = torch.tensor(CFG["target"]["nominal"]) + u[0] * torch.tensor(CFG["target"]["train_half_range"])
        torch.testing.assert_close(env.target[0], expect_target)
    finally:
        env.close()


def test_old_run_configs_read_with_the_keys_they_lacked():
    cfg = load_task_config("DynArmEnv1")
    old = copy.deepcopy(cfg)
    del old["reward"]["avoid"], old["target"]["train_region"], old["target"]["wide_box"], old["target"]["wide_clearance"]
    migrated = migrate({"task": old, "eval": {"task_config": old}})
    assert migrated["task"] == migrated["eval"]["task_config"] == cfg
    from dynarm import rundir

    c = rundir.load_config(str(FIXTURE_RUNS / "DynArmEnv1-sac-improved-s0"))
    assert c["reading"] == "paper" and c["task"]["reward"]["avoid"] == "paper"
    older = rundir.load_config(FIXTURE_RUNS / "DynArmEnv1-sac-improved-s7")  # before compile and record
    assert older["compile"] is False and older["record"] is True


def test_table3_both_ways_and_wilson_intervals():
    from dynarm.trial_stats import table3, wilson_interval

    def ep(ret, length, outcome):
        return {"return": ret, "length": length, "success": outcome == "s", "collision": outcome == "c",
                "timeout": outcome == "t"}

    r = table3([ep(10.0, 20, "s"), ep(12.0, 30, "s"), ep(-15.0, 5, "c"), ep(-40.0, 100, "t")])
    assert r["success_pct"] == 50.0 and r["collision_pct"] == 25.0 and r["timeout_pct"] == 25.0
    assert r["avg_reward"] == pytest.approx(-8.25) and r["avg_steps"] == pytest.approx(38.75)
    assert r["avg_reward_success"] == 11.0 and r["reward_var_success"] == 1.0
    assert r["avg_steps_success"] == 25.0 and r["step_var_success"] == 25.0
    assert r["success_ci"] == pytest.approx([100 * v for v in wilson_interval(2, 4)])
    none = table3([ep(-15.0, 5, "c")])
    assert none["avg_reward_success"] is None and none["success_ci"][0] == 0.0


def test_suite_table_across_runs(tmp_path):
    import json

    import yaml

    from dynarm.tools.suite_table import collect, suite_summary
    from dynarm.trial_stats import table3

    def ep(ok):
        return {"return": 10.0 if ok else -15.0, "length": 30 if ok else 4, "success": ok, "collision": not ok,
                "timeout": False}

    for seed, k in ((0, 3), (1, 1)):
        run = tmp_path / "runs" / f"DynArmEnv1-sac-improved-s{seed}"
        (run / "suite").mkdir(parents=True)
        (run / "config.yaml").write_text(yaml.safe_dump({"task": {"name": "DynArmEnv1"}, "algo": {"name": "sac"},
                                                         "variant": "improved", "seed": seed}))
        r = {"set": {"hash": "abc"}, "trials": 4, **table3([ep(i < k) for i in range(4)])}
        (run / "suite" / "crossing.json").write_text(json.dumps(r))
    df = collect([str(tmp_path / "runs")])
    assert df.height == 2 and set(df["reading"]) == {"paper"} and sorted(df["success_pct"]) == [25.0, 75.0]
    text = suite_summary(df, {"crossing": {"controllers": {"random": {"success_pct": 0.0}, "ik": {"success_pct": 26.2},
                                                            "potential_field": {"success_pct": 74.8}}}})
    proto = df["protocol"][0]
    assert df["protocol"].n_unique() == 1  # the same training config but the seed
    assert "| DynArmEnv1 (paper) sac improved | 50.0 [25.0–75.0] (2) |" in text
    assert "| IK alone | 26.2 |" in text and f"| DynArmEnv1-sac-improved-s1 | paper | {proto} | crossing | 25.0 [" in text
    # write_suite with settings keeps only those runs (analyze --setting)
    from dynarm.tools.suite_table import write_suite

    assert write_suite([str(tmp_path / "runs")], tmp_path / "all", tmp_path / "no-baselines", {"paper"})
    assert "(paper) sac improved | 50.0" in (tmp_path / "all" / "suite.md").read_text()
    assert write_suite([str(tmp_path / "runs")], tmp_path / "none", tmp_path / "no-baselines", {"varied"}) == []
    assert not (tmp_path / "none").exists()


def test_between_placement_puts_the_cylinders_near_the_path_clear_of_arm_and_target():
    from dynarm.task import make_env
    from dynarm.task.geometry import start_clearance

    env = make_env("DynArmEnv2", **{"obstacles.train_placement": "between"})
    try:
        c = env.cfg
        nominal = torch.tensor(c["obstacles"]["centres"])
        tip0 = env._tip0.cpu().double()
        env.reset(seed=3)
        fallbacks, seen = 0, []
        for _ in range(60):
            env.reset()
            pos, target = env.obstacle_pos[0].cpu().double(), env.target[0].cpu().double()
            q = env.agent.robot.get_qpos().cpu().double()
            assert start_clearance(q, pos[None], c) >= c["start"]["min_clearance"] - 1e-6
            if torch.allclose(pos.float(), nominal):
                fallbacks += 1
                continue
            along = target[:2] - tip0[:2]
            rel = pos[:, :2] - tip0[:2]
            f = (rel @ along) / along.dot(along)
            side = (rel[:, 0] * along[1] - rel[:, 1] * along[0]).abs() / along.norm()
            assert ((f >= 0.2 - 1e-6) & (f <= 0.8 + 1e-6)).all() and (side <= 0.25 + 1e-6).all()
            reach = c["obstacles"]["radius"] + c["target"]["wide_clearance"] + c["obstacles"]["box_half_width"]
            assert ((pos[:, :2] - target[:2]).norm(dim=-1) >= reach - 1e-6).all()
            seen.append(pos)
        assert fallbacks <= 3  # measured: 1 % of 200 resets
        assert torch.stack(seen).std(0)[:, :2].min() > 0.05  # they do move around
    finally:
        env.close()


def test_between_fraction_mixes_the_paper_scene_with_placed_cylinders():
    from dynarm.task import make_env

    share = {}
    for fraction in (1.0, 0.5):
        env = make_env("DynArmEnv1", **{"obstacles.train_placement": "between", "obstacles.between_fraction": fraction})
        try:
            nominal = torch.tensor(env.cfg["obstacles"]["centres"])
            env.reset(seed=4)
            at_nominal = 0
            for _ in range(80):
                env.reset()
                at_nominal += bool(torch.allclose(env.obstacle_pos[0].cpu(), nominal))
            share[fraction] = at_nominal / 80
        finally:
            env.close()
    assert share[1.0] <= 0.05  # only the rare fallback
    assert 0.35 <= share[0.5] <= 0.65  # about half the episodes keep the paper's scene


def test_varied_reading_varies_the_training_scenes_and_keeps_the_collision_penalty_whole():
    from dynarm.task import make_env
    from dynarm.task.rewards import reward_table

    cfg = apply_overrides(load_task_config("DynArmEnv2"), task_overrides("varied"))
    assert {t.name: t.blend for t in reward_table(cfg)}["R_done"] == "outside"
    assert {t.name: t.blend for t in reward_table(CFG)}["R_done"] == "beta"  # the paper reading blends it
    env = make_env("DynArmEnv2", task_config=cfg)
    try:
        nominal = torch.tensor(cfg["obstacles"]["centres"])
        q0 = torch.tensor(cfg["start"]["q"])
        env.reset(seed=2)
        at_nominal, targets, starts = 0, [], []
        for _ in range(60):
            env.reset()
            at_nominal += bool(torch.allclose(env.obstacle_pos[0].cpu(), nominal))
            targets.append(env.target[0].cpu().clone())
            starts.append(env.agent.robot.get_qpos()[0].cpu().clone())
        targets, starts = torch.stack(targets), torch.stack(starts)
        lo, hi = (torch.tensor(v) for v in cfg["target"]["wide_box"])
        assert 0.3 <= at_nominal / 60 <= 0.7  # about half the episodes keep the paper's scene
        assert ((targets >= lo - 1e-6) & (targets <= hi + 1e-6)).all() and targets.std(0)[:2].min() > 0.1
        spread = (starts - q0).abs()
        assert spread.max() <= 0.25 + 1e-6 and spread.max() > 0.1  # wider than the paper reading's ±0.05
    finally:
        env.close()


def test_a_policy_exported_before_the_ensemble_networks_loads_as_the_same_function():
    from dynarm import load_policy

    path = FIXTURE_RUNS / "DynArmEnv1-sac-improved-s7" / "policy.pt"
    p = torch.load(path, weights_only=True)["actor"]
    obs = torch.randn(16, 12, generator=torch.Generator().manual_seed(0))
    h = torch.relu(obs @ p["trunk.0.weight"].T + p["trunk.0.bias"])
    h = torch.relu(h @ p["trunk.2.weight"].T + p["trunk.2.bias"])
    expect = torch.tanh(h @ p["mean.weight"].T + p["mean.bias"])  # nn.Linear layers, as that commit ran them
    torch.testing.assert_close(load_policy(path).act(obs, deterministic=True), expect, atol=1e-5, rtol=0)


# ---------------------------------------------------------------------------- scene by scene
K = 8  # trials of the small end-to-end evaluation


def test_per_trial_results_of_the_suite_agree_with_the_aggregates_and_meet_scene_by_scene(tmp_path):
    import json
    import shutil
    import statistics

    from dynarm.evaluate import evaluate_baselines, evaluate_run
    from dynarm.head_to_head import compare_trials

    run = tmp_path / "DynArmEnv1-sac-traditional-s0"
    shutil.copytree(FIXTURE_RUNS / "DynArmEnv1-sac-traditional-s0", run, ignore=shutil.ignore_patterns("suite"))
    base = evaluate_baselines(["crossing"], tmp_path / "baselines", trials=K, progress=False)["crossing"]
    mine = evaluate_run(run, sets=["crossing"], trials=K, progress=False, baselines_dir=tmp_path / "baselines")["crossing"]
    # the files hold what was returned (each per-trial field on one line)
    assert json.loads((run / "suite" / "crossing.json").read_text()) == mine
    assert json.loads((tmp_path / "baselines" / "crossing.json").read_text()) == base
    lines = [line.strip().rstrip(",") for line in (run / "suite" / "crossing.json").read_text().splitlines()]
    assert all(f'"{f}": {json.dumps(v, separators=(",", ":"))}' in lines for f, v in mine["per_trial"].items())
    for r in [mine, *base["controllers"].values()]:
        t = r["per_trial"]
        assert set(t) == {"outcome", "steps", "return", "path_length", "clearance"}
        assert all(len(v) == K for v in t.values()) and set(t["outcome"]) <= set("sct")
        for letter, key in (("s", "success_pct"), ("c", "collision_pct"), ("t", "timeout_pct")):
            assert t["outcome"].count(letter) == pytest.approx(r[key] * K / 100)
        assert statistics.fmean(t["steps"]) == r["avg_steps"]
        assert statistics.fmean(t["return"]) == pytest.approx(r["avg_reward"], abs=1e-3)
        won = [n for n, o in zip(t["steps"], t["outcome"]) if o == "s"]
        assert (statistics.fmean(won) if won else None) == r["avg_steps_success"]
        assert all(p > 0 for p in t["path_length"]) and all(c >= 0 for c in t["clearance"])
    h = compare_trials(mine["per_trial"], base["controllers"]["potential_field"]["per_trial"])
    assert h["both"] + h["only_policy"] + h["only_baseline"] + h["neither"] == K
    summary = (run / "suite" / "summary.md").read_text()
    assert f"| crossing | Potential field | {h['both']} | " in summary and "| crossing | IK alone |" in summary
    assert "fast: left out" not in summary  # only crossing was evaluated here


def test_path_length_runs_from_the_start_tip_through_every_step():
    from dynarm.evaluate import path_length

    q = [0.1, 0.5, -0.4, 0.2, 0.3, 0.0]
    tip = arm.ee_position(arm.forward_kinematics(torch.tensor([q], dtype=torch.float64)))[0].tolist()
    steps = [{"q": q, "ee_pos": [tip[0] + 0.3, tip[1], tip[2]]}, {"q": q, "ee_pos": [tip[0] + 0.3, tip[1] + 0.4, tip[2]]}]
    assert path_length(steps) == pytest.approx(0.7)


def _trials(outcome, steps, path):
    return {"outcome": outcome, "steps": steps, "return": [0.0] * len(outcome), "path_length": path,
            "clearance": [0.1] * len(outcome)}


# scene: both / only policy / only baseline / only baseline (policy timed out) / only policy (baseline
# timed out) / neither / both
POLICY = _trials("ssctsc" + "s", [30, 40, 5, 100, 35, 7, 50], [1.0, 1.2, 0.2, 2.0, 0.9, 0.1, 1.5])
FIELD = _trials("scsstc" + "s", [34, 9, 40, 45, 100, 8, 40], [1.1, 0.3, 1.0, 1.3, 2.5, 0.2, 1.0])


def test_head_to_head_counts_a_hand_made_pair_and_sum_to_the_trials():
    from dynarm.head_to_head import compare_trials

    h = compare_trials(POLICY, FIELD)
    assert {k: h[k] for k in ("both", "only_policy", "only_baseline", "neither", "only_policy_t", "only_baseline_t")} == {
        "both": 2, "only_policy": 2, "only_baseline": 2, "neither": 1, "only_policy_t": 1, "only_baseline_t": 1}
    assert h["d_steps"] == 3 and h["d_path"] == pytest.approx(0.2)  # medians of [-4, 10] and [-0.1, 0.5]
    assert h["path_ratio"] == pytest.approx((1.0 / 1.1 + 1.5 / 1.0) / 2)  # median of the two ratios
    rng = np.random.default_rng(0)
    a, b = ("".join(rng.choice(list("sct"), 500)) for _ in range(2))
    h = compare_trials(_trials(a, [1] * 500, [0.0] * 500), _trials(b, [2] * 500, [0.0] * 500))
    assert h["both"] + h["only_policy"] + h["only_baseline"] + h["neither"] == 500
    assert h["both"] == sum(x == y == "s" for x, y in zip(a, b)) and h["d_steps"] == -1
    none = compare_trials(_trials("cc", [1, 1], [0, 0]), _trials("ss", [1, 1], [0, 0]))
    assert none["d_steps"] is None and none["path_ratio"] is None
    with pytest.raises(ValueError, match="not the same scenes"):
        compare_trials(POLICY, _trials("s", [1], [1.0]))


def test_head_to_head_tables_per_run_and_across_runs_and_old_files_give_a_note(tmp_path):
    import json

    import yaml

    from dynarm.evaluate import suite_markdown
    from dynarm.head_to_head import head_to_head_markdown
    from dynarm.tools.suite_table import collect, suite_summary
    from dynarm.trial_stats import table3

    def ep(o):
        return {"return": 1.0, "length": 30, "success": o == "s", "collision": o == "c", "timeout": o == "t"}

    ik = _trials("s" * 7, [30] * 7, POLICY["path_length"])  # the same paths, to the metre
    baselines = {"crossing": {"set": {"hash": "abc"}, "controllers": {
        "random": table3([ep("c")] * 7), "potential_field": {**table3([ep(o) for o in FIELD["outcome"]]), "per_trial": FIELD},
        "ik": {**table3([ep("s")] * 7), "per_trial": ik}}}}
    new = {"set": {"hash": "abc"}, "trials": 7, **table3([ep(o) for o in POLICY["outcome"]]), "per_trial": POLICY}
    old = {k: v for k, v in new.items() if k != "per_trial"}
    text = head_to_head_markdown({"crossing": new}, baselines)
    assert ("| crossing | Potential field | 2 | 2 (1 timeout) | 2 (1 timeout) | 1 | policy slower by 3 steps "
            "| policy longer by 0.2 m |") in text
    assert "| crossing | IK alone | 4 | 0 | 3 (1 timeout) | 0 | policy slower by 7.5 steps | same |" in text
    # an older run file, an older baseline file, another suite version: a note each, no table, no error
    assert "crossing: left out, no per-trial results in the run's file" in head_to_head_markdown({"crossing": old}, baselines)
    assert "| Set |" not in head_to_head_markdown({"crossing": old}, baselines)
    bare = {"crossing": {**baselines["crossing"], "controllers": {k: table3([ep("s")] * 7) for k in ("random", "ik", "potential_field")}}}
    assert "left out, no per-trial results in the baselines' file" in head_to_head_markdown({"crossing": new}, bare)
    moved = {**new, "set": {"hash": "def"}}
    assert "other scenes (set hash def, the baselines' abc)" in head_to_head_markdown({"crossing": moved}, baselines)
    assert "Scene by scene" in suite_markdown("run", {"crossing": old}, baselines)
    # across runs: seed 0 with per-trial results, seed 1 without
    for seed, r in ((0, new), (1, old)):
        run = tmp_path / "runs" / f"DynArmEnv1-sac-improved-s{seed}"
        (run / "suite").mkdir(parents=True)
        (run / "config.yaml").write_text(yaml.safe_dump({"task": {"name": "DynArmEnv1"}, "algo": {"name": "sac"},
                                                         "variant": "improved", "seed": seed}))
        (run / "suite" / "crossing.json").write_text(json.dumps(r))
    df = collect([str(tmp_path / "runs")], baselines)
    assert df.filter(pl_col_seed(0))["potential_field_only_policy"].to_list() == [2]
    assert df.filter(pl_col_seed(1))["potential_field_only_policy"].to_list() == [None]
    text = suite_summary(df, baselines)
    assert "| Policy vs potential field | crossing |" in text and "| DynArmEnv1 (paper) sac improved | 2.0 / 2.0 (1) |" in text
    assert "| DynArmEnv1 (paper) sac improved | 0.0 / 3.0 (1) |" in text  # against IK alone
    assert "| Policy: path ÷ potential field's | crossing |" in text
    assert "| DynArmEnv1 (paper) sac improved | 1.20 [1.20–1.20] (1) |" in text  # seed 1 has no per-trial results
    assert "(1 run(s), some sets or all): DynArmEnv1-sac-improved-s1" in text
    assert collect([str(tmp_path / "runs")])["potential_field_both"].null_count() == 2  # no baselines given


def pl_col_seed(seed):
    import polars as pl

    return pl.col("seed") == seed
