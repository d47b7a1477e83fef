"""Nothing a command wrote is overwritten without ``--force``: evaluation (of a dataset run, of an
exported run, on the suite), the baselines, an export and an analysis' output. Without
``--force`` one ``error:`` line, exit status 2, every file byte for byte as it was; with it the
old files are moved into a ``set-aside-<why>-<time>/`` folder, their bytes whole. Everything
runs on scratch copies in tmp_path (never on the committed results/)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest
import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic import EpisodeSpec, finish_eval, write_run

from dynarm import evaluate
from dynarm.tools import analyze, export
from dynarm.tools.suite_table import collect

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
EXPORT = ROOT / "results" / "runs" / "matrix" / "DynArmEnv2-varied-sac-improved-s0-d3b3b40f"
TRIALS = "2"


def snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(Path(root).rglob("*")) if p.is_file()}


def refused(rc: int, err: str, *says: str) -> None:
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("error:"), (rc, err)
    assert all(s in lines[0] for s in says), lines[0]
    assert "--force" in lines[0]


def set_aside_folder(folder: Path, why: str) -> Path:
    found = sorted(Path(folder).glob(f"set-aside-{why}-*"))
    assert len(found) == 1, found
    return found[0]


def exported_copy(tmp_path: Path, *, suite: bool = False) -> Path:
    run = tmp_path / "runs" / EXPORT.name
    shutil.copytree(EXPORT, run, ignore=None if suite else shutil.ignore_patterns("suite"))
    return run


def test_evaluate_sets_an_earlier_evaluation_aside_only_with_force(tmp_path, capsys):
    run = exported_copy(tmp_path)
    (run / "mcap").mkdir()
    (run / "mcap" / "eval-00000.mcap").write_bytes(b"an earlier evaluation's recording")
    before = snapshot(run)
    refused(evaluate.main([str(run), "--trials", TRIALS, "--no-progress"]), capsys.readouterr().err,
            "already has an evaluation", "eval/results.json", "mcap/eval-00000.mcap")
    assert snapshot(run) == before
    assert evaluate.main([str(run), "--trials", TRIALS, "--no-progress", "--force"]) == 0
    aside = set_aside_folder(run / "mcap", "replaced-eval")
    assert (aside / "eval-00000.mcap").read_bytes() == before["mcap/eval-00000.mcap"]
    aside = set_aside_folder(run / "eval", "replaced-eval")
    for name in ("results.json", "results.md"):
        assert (aside / name).read_bytes() == before[f"eval/{name}"]
    assert '"trials": 2' in (run / "eval" / "results.json").read_text()


def test_evaluate_an_exported_run_refuses_to_replace_its_results(tmp_path):
    """As a user would type it: ``python -m dynarm.evaluate results/runs/<run> --trials 3``."""
    import subprocess

    run = exported_copy(tmp_path)
    before = snapshot(run)
    cmd = [sys.executable, "-m", "dynarm.evaluate", str(run), "--trials", TRIALS, "--no-progress"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    refused(p.returncode, p.stderr, "already has an evaluation", "eval/results.json")
    assert snapshot(run) == before
    p = subprocess.run([*cmd, "--force"], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    aside = set_aside_folder(run / "eval", "replaced-eval")
    assert snapshot(aside) == {k.removeprefix("eval/"): v for k, v in before.items() if k.startswith("eval/")}


def test_suite_evaluation_refuses_to_replace_a_set_or_the_summary(tmp_path, capsys):
    run = exported_copy(tmp_path, suite=True)
    before = snapshot(run)
    refused(evaluate.main([str(run), "--set", "crossing", "--trials", TRIALS, "--no-progress"]),
            capsys.readouterr().err, "already has suite results for crossing")
    (run / "suite" / "crossing.json").unlink()  # a set not evaluated yet: the summary of the others stays
    refused(evaluate.main([str(run), "--set", "crossing", "--trials", TRIALS, "--no-progress"]),
            capsys.readouterr().err, "summary.md")
    assert snapshot(run) == {k: v for k, v in before.items() if k != "suite/crossing.json"}
    assert evaluate.main([str(run), "--set", "crossing", "--trials", TRIALS, "--no-progress", "--force",
                          "--baselines-dir", str(tmp_path / "none")]) == 0
    aside = set_aside_folder(run / "suite", "replaced-suite")
    assert snapshot(aside) == {"summary.md": before["suite/summary.md"]}
    assert (run / "suite" / "paper.json").read_bytes() == before["suite/paper.json"]  # not asked for: untouched


def test_baselines_refuse_to_replace_the_committed_ones(tmp_path, monkeypatch, capsys):
    """``python -m dynarm.evaluate --baselines --set paper --trials 5`` in a checkout."""
    base = tmp_path / evaluate.BASELINES_DIR
    base.mkdir(parents=True)
    shutil.copy2(ROOT / evaluate.BASELINES_DIR / "paper.json", base / "paper.json")
    before = snapshot(base)
    monkeypatch.chdir(tmp_path)  # the default --baselines-dir is relative: this copy's
    refused(evaluate.main(["--baselines", "--set", "paper", "--trials", TRIALS, "--no-progress"]),
            capsys.readouterr().err, "paper.json")
    assert snapshot(base) == before
    assert evaluate.main(["--baselines", "--set", "paper", "--trials", TRIALS, "--no-progress", "--force"]) == 0
    assert snapshot(set_aside_folder(base, "replaced-baselines")) == before
    assert '"trials": 2' in (base / "paper.json").read_text()
    assert evaluate.load_baselines(base)["paper"]["trials"] == 2  # the set-aside file is not read


@pytest.fixture
def dataset(tmp_path) -> Path:
    specs = [EpisodeSpec(length=6, ret=2.0 + s, success=s % 2 == 0, scenario=s, jerk=0.2) for s in range(4)]
    run = write_run(tmp_path / "datasets", train_episodes=12, eval_specs=specs)
    (run / "checkpoints").mkdir()
    torch.save({"actor": {"w": torch.arange(4.0)}}, run / "checkpoints" / "final_agent.pt")
    finish_eval(run, trials=len(specs))
    return run


def test_export_sets_an_earlier_export_aside_only_with_force(dataset, tmp_path, capsys):
    out = tmp_path / "exports"
    assert export.main([str(dataset), "--out", str(out), "--commit", "abc1234"]) == 0
    dest = out / dataset.name
    (dest / "suite").mkdir()
    (dest / "suite" / "paper.json").write_text((EXPORT / "suite" / "paper.json").read_text())
    before, earlier = snapshot(out), snapshot(dest)
    capsys.readouterr()
    refused(export.main([str(dataset), "--out", str(out), "--commit", "def5678"]), capsys.readouterr().err, str(dest))
    assert snapshot(out) == before
    assert export.main([str(dataset), "--out", str(out), "--commit", "def5678", "--force"]) == 0
    aside = set_aside_folder(dest, "replaced-export")
    assert str(aside) in capsys.readouterr().out
    assert snapshot(aside / dataset.name) == earlier
    assert (dest / "commit.txt").read_text() == "def5678\n"
    assert (dest / "suite" / "paper.json").read_bytes() == earlier["suite/paper.json"]  # kept, as before
    # the export set aside is not a second run to the suite table (nor to the run finders)
    assert collect([str(out)])["run"].to_list() == [dataset.name]


def test_analyze_sets_an_earlier_analysis_aside_only_with_force(dataset, tmp_path, capsys):
    out = tmp_path / "analysis"
    args = [str(dataset.parent), "--out", str(out), "--reps", "20", "-q", "--baselines-dir", str(tmp_path / "none")]
    assert analyze.main(args) == 0
    before = snapshot(out)
    assert {"table3.md", "runs.csv", "load_report.txt", "fig7_returns_DynArmEnv2.png"} <= set(before)
    capsys.readouterr()
    refused(analyze.main(args), capsys.readouterr().err, "holds an earlier analysis")
    assert snapshot(out) == before
    assert analyze.main([*args, "--force"]) == 0
    assert snapshot(set_aside_folder(out, "replaced-analysis")) == before


def test_analysis_output_over_single_table_and_figure_files(dataset, tmp_path, capsys):
    """An --out holding any file the tables or figures would write (here a figure of another
    task and scenario, and the suite table) is refused; other files there are never touched."""
    out = tmp_path / "committed"
    out.mkdir()
    planted = {"fig9_paths_DynArmEnv1_scenario3.png": b"a figure", "suite.md": b"a suite table",
               "table3_paper.csv": b"a table"}
    for name, data in planted.items():
        (out / name).write_bytes(data)
    (out / "notes.md").write_text("the user's own")
    before = snapshot(out)
    args = [str(dataset.parent), "--out", str(out), "--reps", "20", "-q"]
    refused(analyze.main(args), capsys.readouterr().err, "holds an earlier analysis")
    assert snapshot(out) == before
    assert analyze.main([*args, "--force"]) == 0
    assert snapshot(set_aside_folder(out, "replaced-analysis")) == planted
    assert (out / "notes.md").read_text() == "the user's own"
    assert not (out / "fig9_paths_DynArmEnv1_scenario3.png").exists()


# ---------------------------------------------------------------------------- what training refuses
def _edit(key: str, value):
    def edit(path: Path) -> None:
        c = yaml.safe_load(path.read_text())
        *parents, leaf = key.split(".")
        node = c
        for k in parents:
            node = node[k]
        node[leaf] = value
        path.write_text(yaml.safe_dump(c, sort_keys=False))
    return edit


MALFORMED = {
    "not YAML": (lambda path: path.write_text(path.read_text() + "\n: : [\n"), "not readable YAML"),
    "wrong type": (_edit("task.dt", "fast"), "dt='fast' must be a number"),
    "out of range": (_edit("algo.gamma", 7), "gamma=7 out of range"),
}


@pytest.mark.parametrize("case", MALFORMED)
@pytest.mark.parametrize("entry", ["analyze", "replay", "evaluate", "export"])
def test_every_entry_point_refuses_a_malformed_config(entry, case, dataset, tmp_path, capsys):
    from dynarm.tools import replay

    edit, says = MALFORMED[case]
    run = dataset if entry == "export" else exported_copy(tmp_path)
    edit(run / "config.yaml")
    before, out = snapshot(run), tmp_path / "out"
    rc = {"analyze": lambda: analyze.main([str(run.parent), "--out", str(out), "-q"]),
          "replay": lambda: replay.main([str(run), "-q"]),
          "evaluate": lambda: evaluate.main([str(run), "--trials", TRIALS, "--no-progress", "--force"]),
          "export": lambda: export.main([str(run), "--out", str(out), "--commit", "abc1234"])}[entry]()
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("error:") and says in lines[0], (rc, lines)
    assert snapshot(run) == before and not out.exists()


def test_analyze_of_nothing_readable_in_the_checkout_writes_nothing(tmp_path, monkeypatch, capsys):
    """Inside the checkout the committed baselines are found; they are no reason to write a suite table."""
    run = tmp_path / "junk" / "run"
    (run / "mcap").mkdir(parents=True)
    (run / "config.yaml").write_text("[not, a, mapping]\n")
    (run / "mcap" / "train-00000.mcap").write_bytes(b"not an MCAP file")
    monkeypatch.chdir(ROOT)
    rc = analyze.main([str(run.parent), "--out", str(tmp_path / "X"), "-q"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("error: no readable run"), lines
    assert not (tmp_path / "X").exists()


def test_a_suite_run_interrupted_says_which_set_and_keeps_the_sets_before(tmp_path, monkeypatch, capsys):
    run = exported_copy(tmp_path)
    real, calls = evaluate.rollout, []

    def second_set_interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluate, "rollout", second_set_interrupted)
    status = evaluate.main([str(run), "--set", "paper", "--set", "crossing", "--trials", TRIALS, "--no-progress",
                            "--baselines-dir", str(tmp_path / "none")])
    err = capsys.readouterr().err.strip()
    assert status == 130 and err.count("\n") == 0, err
    assert err == "error: interrupted in suite set crossing; sets written: paper; evaluate the rest again with --set"
    assert (run / "suite" / "paper.json").is_file() and not (run / "suite" / "crossing.json").exists()
