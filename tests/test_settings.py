"""A run's training setting (dynarm.tools.settings.setting_of): its label, the hash that keeps runs of one
label but another training apart, and that statistics, tables and figures never pool runs of
different settings. Synthetic runs are written through the real recorder (tests/synthetic.py);
full configs are those of committed runs (results/runs)."""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import polars as pl
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import synthetic
from fixtures import FIXTURE_RUNS
from synthetic import EpisodeSpec, learning_curve, set_keys, write_run

from dynarm import rundir
from dynarm.tools import analyze, figures
from dynarm.tools.load import load
from dynarm.tools.runs import RUN_COLUMNS
from dynarm.tools.settings import setting_hash, setting_of, setting_order, settings_of
from dynarm.tools.stats import aggregate, improvement, run_stats

torch.set_num_threads(1)

RUNS = Path(__file__).resolve().parent.parent / "results" / "runs"
PAPER_RUN = FIXTURE_RUNS / "DynArmEnv1-sac-traditional-s0"  # the paper reading at every default
REACHABLE_RUN = FIXTURE_RUNS / "DynArmEnv1-reachable-sac-improved-s0"


@pytest.fixture(scope="module")
def default() -> dict:
    """A whole resolved run config as config.yaml holds it: DynArmEnv1, SAC, the paper reading
    (written before config versions: a key a test leaves out reads as the runs before it did)."""
    return rundir.read_config(PAPER_RUN, filled=False)


def _with(c: dict, **dotted) -> dict:
    return set_keys(copy.deepcopy(c), {k.replace("__", "."): v for k, v in dotted.items()})


def _as_improved(c: dict) -> dict:
    """The same training as ``c`` with the improved variant's switches (and another seed, paths)."""
    return _with(c, variant="improved", task__guidance=True, task__adaptive_reward=True,
                 eval__task_config__guidance=True, eval__task_config__adaptive_reward=True,
                 seed=5, run_dir="/elsewhere/run", out_dir="/elsewhere", compile=not c["compile"],
                 device="cuda", torch_threads=4, progress=False, record=False)


# ----------------------------------------------------------------------------------------
# the label


def test_the_default_config_is_paper(default):
    assert setting_of(default) == "paper"
    assert setting_of(synthetic.config()) == "paper"  # a config lacking the later keys reads as they were
    assert setting_of({}) == "paper"


def test_reachable(default):
    assert setting_of(rundir.read_config(REACHABLE_RUN)) == "reachable"
    # an option the reading sets is named when a run differs from the reading, not from the paper
    assert setting_of(_with(default, reading="reachable")) == "reachable, nominal targets, paper R_avoid"
    assert setting_of(_with(default, reading="reachable", task__target__train_region="wide",
                            task__reward__avoid="bounded")) == "reachable"
    assert setting_of(_with(default, reading="reachable", task__reward__avoid="bounded")) == "reachable, nominal targets"


def test_a_reading_given_by_hand_is_labelled_and_pooled_as_that_reading(default):
    varied = {f"task__{k.replace('.', '__')}": v
              for k, v in (("done_outside_blend", True), ("obstacles.train_placement", "between"),
                           ("obstacles.between_fraction", 0.5), ("target.train_region", "wide"),
                           ("start.train_half_range", 0.25))}
    named, by_hand = _with(default, reading="varied", **varied), _with(default, **varied)
    assert setting_of(named) == setting_of(by_hand) == "varied"
    assert setting_hash(named) == setting_hash(by_hand)
    assert settings_of({"a": named, "b": _as_improved(by_hand)}) == {"a": "varied", "b": "varied"}
    assert setting_of(_with(by_hand, task__observation="extended")) == "varied, extended obs"
    # one parameter short of the reading: the paper reading with options
    short = _with(default, **{k: v for k, v in varied.items() if k != "task__start__train_half_range"})
    assert setting_of(short) == "paper, between, in 50% of episodes, wide targets, R_done unblended"


def test_options_are_named_in_a_fixed_order(default):
    c = _with(default, task__obstacles__train_placement="between", task__observation="extended")
    assert setting_of(c) == "paper, between, extended obs"
    c = _with(default, train__updates_per_step=0.5, algo__critic_layer_norm=True, episodes=4000,
              task__observation="extended", task__obstacles__train_placement="between", reading="reachable",
              task__target__train_region="wide", task__reward__avoid="bounded")
    assert setting_of(c) == "reachable, between, extended obs, critic LN, ups 0.5, 4000 ep"
    assert setting_of(_with(default, task__reward__avoid="bounded")) == "paper, bounded R_avoid"
    assert setting_of(_with(default, algo__critic_lr=1e-4)) == "paper, critic lr 0.0001"
    assert setting_of(_with(default, algo__critic_lr=3e-4)) == "paper"
    ddpg = _with(default, algo={"name": "ddpg", "critic_layer_norm": False})
    assert setting_of(ddpg) == "paper, no twin critics"  # read without the key: as the DDPG runs before it
    assert setting_of(_with(ddpg, algo__twin_critics=True)) == "paper"
    c = _with(default, task__obstacles__train_placement="between", task__target__train_region="wide",
              task__start__train_half_range=0.25, task__done_outside_blend=True)
    assert setting_of(c) == "paper, between, wide targets, starts ±0.25 rad, R_done unblended"
    assert setting_of(_with(default, train__updates_per_step=1)) == "paper"  # 1 == the default 1.0
    assert setting_of(_with(default, episodes=default["task"]["train_episodes"])) == "paper"


def test_improved_and_traditional_of_one_setting_share_it(default):
    imp = _as_improved(default)
    assert setting_hash(imp) == setting_hash(default)
    assert setting_hash(imp, labelled=True) == setting_hash(default, labelled=True)
    assert settings_of({"trad": default, "imp": imp}) == {"trad": "paper", "imp": "paper"}
    between = {k: _with(c, task__obstacles__train_placement="between") for k, c in (("t", default), ("i", imp))}
    assert set(settings_of(between).values()) == {"paper, between"}


def test_another_difference_adds_a_hash_and_never_pools(default):
    lr = _with(default, algo__actor_lr=1e-3)
    assert setting_of(lr) == "paper"  # alone, nothing to tell it from
    assert setting_hash(lr) != setting_hash(default)
    got = settings_of({"a": default, "b": lr, "c": _as_improved(lr)})
    assert got["a"] == f"paper #{setting_hash(default)}" and got["b"] == got["c"] == f"paper #{setting_hash(lr)}"
    assert got["a"] != got["b"]
    assert setting_of(lr, among=[default, lr]) == got["b"]
    # a known option is in the label, not the hash: no suffix needed to keep these apart
    ups = _with(default, train__updates_per_step=0.5)
    assert setting_hash(ups) == setting_hash(default)
    assert settings_of({"a": default, "b": ups}) == {"a": "paper", "b": "paper, ups 0.5"}
    # runs of another task or algorithm differ anyway: they give nobody a hash
    ddpg = _with(default, algo={"name": "ddpg", "actor_lr": 1e-4, "twin_critics": True})
    assert settings_of({"a": default, "b": ddpg}) == {"a": "paper", "b": "paper"}


def test_setting_order_puts_plain_paper_first():
    labels = ["reachable", "paper, ups 0.5", "paper #abc123", "paper", None, "reachable, between"]
    assert sorted(labels, key=setting_order) == ["paper", "paper #abc123", "paper, ups 0.5", "reachable",
                                                 "reachable, between", None]


def test_committed_runs_settings():
    ds = load([RUNS], tables={"train": ["episodes"]}, progress=False)
    by = {(i.variant, i.setting) for i in ds.infos.values()}
    # (more runs are committed as they finish: these must be among them, and none needs a hash)
    assert by >= {("improved", "paper"), ("improved", "paper, ups 0.5"), ("traditional", "paper"),
                  ("improved", "reachable"), ("traditional", "reachable")}
    assert not any("#" in s for _, s in by)
    assert "setting" in ds.runs.columns and ds.runs["setting"].null_count() == 0


# ----------------------------------------------------------------------------------------
# statistics, tables and figures over two settings

def _eval(success: bool) -> list[EpisodeSpec]:
    return [EpisodeSpec(length=6 + s, ret=(10.0 if success else -5.0) + s, success=success, collision=not success,
                        scenario=s, jerk=0.5, ee_line=0.01) for s in range(4)]


@pytest.fixture(scope="module")
def two_settings(tmp_path_factory) -> Path:
    """Improved and traditional SAC, two seeds each, at reading=paper and at reading=reachable.
    At paper every improved run succeeds and every traditional one fails; at reachable the other
    way round: pooled, P(improvement) would be 0.5; within each setting it is 1 and 0."""
    root = tmp_path_factory.mktemp("settings")
    for reading in ("paper", "reachable"):
        for variant in ("improved", "traditional"):
            ok = (variant == "improved") == (reading == "paper")
            for seed in (0, 1):
                write_run(root, variant=variant, seed=seed, train_episodes=30, eval_specs=_eval(ok),
                          train_returns=synthetic.learning_curve(30, seed=seed, end=10.0 if ok else -5.0),
                          name=f"DynArmEnv2-{reading}-sac-{variant}-s{seed}", overrides={"reading": reading})
    return root


def test_load_tags_the_setting(two_settings):
    ds = load([two_settings], progress=False)
    assert not ds.errors
    assert {i.setting for i in ds.infos.values()} == {"paper", "reachable"}
    assert "setting" in RUN_COLUMNS
    for frame in (ds.episodes, ds.steps, ds.metrics):
        assert frame["setting"].null_count() == 0
        assert frame.filter(pl.col("run").str.contains("reachable"))["setting"].unique().to_list() == ["reachable"]


def test_statistics_pool_only_within_a_setting(two_settings):
    per_run, _ = run_stats(load([two_settings], progress=False))
    agg = aggregate(per_run, reps=200, metrics=["success_pct"])
    assert agg.height == 4 and agg["n"].to_list() == [2, 2, 2, 2]
    got = {(r["setting"], r["variant"]): r["mean"] for r in agg.iter_rows(named=True)}
    assert got == {("paper", "improved"): 100.0, ("paper", "traditional"): 0.0,
                   ("reachable", "improved"): 0.0, ("reachable", "traditional"): 100.0}
    poi = improvement(per_run, reps=200, metrics=["success_pct"])
    assert {r["setting"]: (r["p_improvement"], r["n_better"], r["n_worse"]) for r in poi.iter_rows(named=True)} == {
        "paper": (1.0, 2, 2), "reachable": (0.0, 2, 2)}


def test_analyze_two_settings(two_settings, tmp_path):
    out = tmp_path / "out"
    assert analyze.main([str(two_settings), "--out", str(out), "--reps", "200", "-q"]) == 0
    t3 = pl.read_csv(out / "table3.csv")
    assert t3.select("setting", "variant").rows() == [("paper", "traditional"), ("paper", "improved"),
                                                      ("reachable", "traditional"), ("reachable", "improved")]
    assert t3["n_seeds"].to_list() == [2, 2, 2, 2] and t3["success_pct"].to_list() == [0.0, 100.0, 100.0, 0.0]
    md = (out / "table3.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| Trained on"))
    assert [c.strip() for c in header.split("|")[1:4]] == ["Trained on", "Setting", "Evaluated on"]
    poi = pl.read_csv(out / "improvement.csv").filter(pl.col("metric") == "success_pct")
    assert poi.select("setting", "p_improvement", "n_better", "n_worse").rows() == [("paper", 1.0, 2, 2),
                                                                                   ("reachable", 0.0, 2, 2)]
    for name in ("runs", "aggregate", "improvement"):
        assert "setting" in pl.read_csv(out / f"{name}.csv").columns
        assert "| Setting" in (out / f"{name}.md").read_text()
    assert (out / "fig9_paths_DynArmEnv2_scenario0.png").is_file()


def test_analyze_one_setting(two_settings, tmp_path, capsys):
    out = tmp_path / "out"
    assert analyze.main([str(two_settings), "--setting", "reachable", "--out", str(out), "--reps", "200", "-q"]) == 0
    t3 = pl.read_csv(out / "table3.csv")
    assert t3.select("setting", "variant").rows() == [("reachable", "traditional"), ("reachable", "improved")]
    assert set(pl.read_csv(out / "runs.csv")["setting"].to_list()) == {"reachable"}
    capsys.readouterr()
    assert analyze.main([str(two_settings), "--setting", "varied", "--out", str(tmp_path / "x"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: no run has the setting 'varied'; the settings here: paper; reachable"
    assert not (tmp_path / "x").exists()


def _drawn(monkeypatch, make, read) -> list:
    """``read(figure)`` for every figure ``make()`` draws (figures are kept open to read them)."""
    plt.close("all")
    monkeypatch.setattr(plt, "close", lambda *a, **k: None)
    try:
        make()
        return [read(plt.figure(n)) for n in plt.get_fignums()]
    finally:
        monkeypatch.undo()
        plt.close("all")


def _legends(monkeypatch, make) -> list[list[str]]:
    """The legend texts of every figure ``make()`` draws."""
    return _drawn(monkeypatch, make, lambda fig: [t.get_text() for ax in fig.axes if ax.get_legend()
                                                  for t in ax.get_legend().get_texts()])


def _titles(monkeypatch, make) -> list[list[str]]:
    """The titles of the visible axes of every figure ``make()`` draws."""
    return _drawn(monkeypatch, make, lambda fig: [ax.get_title() for ax in fig.axes
                                                  if ax.get_visible() and ax.get_title()])


def test_training_figures_one_panel_per_setting(two_settings, tmp_path, monkeypatch):
    ds = load([two_settings], tables={"train": ["episodes"]}, progress=False)
    make = lambda: figures.training_figures(ds.episodes, tmp_path)  # noqa: E731
    legends = _legends(monkeypatch, make)
    assert len(legends) == 3  # returns, success, rate/beta
    assert legends[0] == ["Traditional (n=2)", "Improved (n=2)"] * 2  # a line per variant in each panel
    titles = _titles(monkeypatch, make)
    assert titles[0] == ["DynArmEnv2 (paper) — SAC", "DynArmEnv2 (reachable) — SAC"]
    assert len(titles[2]) == 2  # rate and beta: two axes per panel, titled once


def test_training_figures_grid_of_settings_and_algorithms(tmp_path, monkeypatch):
    """Several algorithms: a row per setting, a column per algorithm, empty cells hidden,
    one y scale per quantity across panels."""
    root = tmp_path / "runs"
    for setting, algo, v, curve in [("paper", "sac", "improved", (-10, 10)), ("paper", "ddpg", "improved", (-40, 0)),
                                    ("paper", "ddpg", "traditional", (-20, 5)), ("varied", "sac", "improved", (0, 30))]:
        write_run(root, algo=algo, variant=v, train_returns=learning_curve(30, start=curve[0], end=curve[1]),
                  name=f"{setting}-{algo}-{v}", overrides={"reading": setting} if setting != "paper" else None)
    ds = load([root], tables={"train": ["episodes"]}, progress=False)
    fig7 = _drawn(monkeypatch, lambda: figures.training_figures(ds.episodes, tmp_path / "out"),
                  lambda fig: ([ax.get_title() for ax in fig.axes if ax.get_visible()],
                               [ax.get_visible() for ax in fig.axes],
                               {ax.get_ylim() for ax in fig.axes if ax.get_visible()}))[0]
    titles, visible, ylims = fig7
    assert titles == ["DynArmEnv2 (paper) — SAC", "DynArmEnv2 (paper) — DDPG", "DynArmEnv2 (varied) — SAC"]
    assert visible == [True, True, True, False]  # (varied, DDPG) has no runs
    assert len(ylims) == 1
    (lo, hi), = ylims
    assert lo <= -40 and hi >= 30


def test_path_figure_rows_per_setting(two_settings, tmp_path, monkeypatch):
    ds = load([two_settings], progress=False)
    ev = ds.steps.filter(pl.col("split") == "eval")
    titles: list[str] = []

    def make():
        written = figures.path_figures(ev, ds.episodes.filter(pl.col("split") == "eval"), tmp_path)
        assert [p.name for p in written] == ["fig9_paths_DynArmEnv2_scenario0.png"]
        titles.extend(ax.get_title() for ax in plt.figure(plt.get_fignums()[-1]).axes if ax.get_visible())

    _legends(monkeypatch, make)
    assert [t.split(",")[0] for t in titles] == ["Traditional SAC (paper)", "Improved SAC (paper)",
                                                 "Traditional SAC (reachable)", "Improved SAC (reachable)"]


def test_suite_table_pools_by_setting(default, tmp_path):
    import json

    import yaml

    from dynarm.tools.suite_table import collect, suite_summary
    from dynarm.trial_stats import table3

    def ep(ok):
        return {"return": 10.0 if ok else -15.0, "length": 30 if ok else 4, "success": ok, "collision": not ok,
                "timeout": False}

    lr = _with(default, algo__actor_lr=1e-3)
    runs = {"paper-imp": (_as_improved(default), 4), "paper-trad": (default, 0),
            "reach-imp": (_as_improved(_with(default, reading="reachable", task__target__train_region="wide",
                                               task__reward__avoid="bounded")), 2), "lr-imp": (_as_improved(lr), 1)}
    for name, (c, k) in runs.items():
        run = tmp_path / "runs" / name
        (run / "suite").mkdir(parents=True)
        (run / "config.yaml").write_text(yaml.safe_dump(c))
        r = {"set": {"hash": "abc"}, "trials": 4, **table3([ep(i < k) for i in range(4)])}
        (run / "suite" / "crossing.json").write_text(json.dumps(r))
    df = collect([str(tmp_path / "runs")])
    setting = dict(zip(df["run"], df["setting"]))
    h, h_lr = setting_hash(default), setting_hash(lr)
    assert setting == {"paper-imp": f"paper #{h}", "paper-trad": f"paper #{h}", "reach-imp": "reachable",
                       "lr-imp": f"paper #{h_lr}"}
    protocol = dict(zip(df["run"], df["protocol"]))
    assert protocol["paper-imp"] == protocol["paper-trad"] != protocol["reach-imp"]
    text = suite_summary(df, {})
    rows = [line for line in text.splitlines() if line.startswith("| DynArmEnv1 (")]
    default_rows = [f"| DynArmEnv1 (paper #{h}) sac traditional | 0.0 [0.0–0.0] (1) |",
                    f"| DynArmEnv1 (paper #{h}) sac improved | 100.0 [100.0–100.0] (1) |"]
    lr_rows = [f"| DynArmEnv1 (paper #{h_lr}) sac improved | 25.0 [25.0–25.0] (1) |"]
    # the paper reading's settings (in the order of their hashes) before the reachable one
    assert rows == (default_rows + lr_rows if h < h_lr else lr_rows + default_rows) + [
        "| DynArmEnv1 (reachable) sac improved | 50.0 [50.0–50.0] (1) |"]
