"""The suite's summary across runs: every run's results on every set of the evaluation suite
(``<run>/suite/<set>.json``, written by ``python -m dynarm.evaluate <run> --suite``), one
row per run, then per policy (task, training setting, algorithm, variant) over its seeds,
with the no-training baselines of the same sets beside them.

Runs pool only within one training setting, ``tools.load.setting_of`` as in every other
table: the reading, then each option changed from its default (``paper``, ``reachable``,
``paper, between, extended obs``, ``paper, ups 0.5``), plus `` #<6 hex>`` where runs of one
label were trained otherwise in another way. The per-run table also gives each run's
protocol: six hex digits of everything it was trained with but its seed, paths and the
variant's own switches (improved and traditional runs of one setting share it)."""

from __future__ import annotations

import json
from pathlib import Path

import polars as pl

from dynarm.rundir import RunDirError, read_config

from .load import find_runs, setting_hash, setting_order, settings_of
from .tables import VARIANT_ORDER

ROW_KEYS = ("success_pct", "collision_pct", "timeout_pct", "avg_reward", "avg_steps", "avg_reward_success",
            "avg_steps_success")
BASELINE_NAMES = {"random": "Random", "ik": "IK alone", "potential_field": "Potential field"}
ALGO_ORDER = {"sac": 0, "ddpg": 1}


def _run_dirs(roots: list[str]) -> list[Path]:
    """Run directories with suite results under ``roots`` (runs themselves or folders of runs, any depth)."""
    found = set()
    for root in roots:
        for p in Path(root).glob("**/suite/*.json"):
            found.add(p.parent.parent)
    return sorted(found)


def _config(run: Path) -> dict:
    """A run's config as the analysis reads it (keys added later filled in); else the YAML as
    it is (a config that does not name a whole run); {} if unreadable."""
    try:
        return read_config(run)
    except RunDirError:
        import yaml

        try:
            c = yaml.safe_load((run / "config.yaml").read_text())
        except (OSError, yaml.YAMLError, UnicodeDecodeError):
            return {}
        return c if isinstance(c, dict) else {}


def collect(roots: list[str]) -> pl.DataFrame:
    """One row per (run, set)."""
    suite_runs = _run_dirs(roots)
    # The setting of each run among every run under roots (as tools.load labels them), so a
    # run's setting here is the one it has in the other tables.
    others, _ = find_runs(roots)
    configs = {str(r.resolve()): _config(r) for r in {*suite_runs, *others}}
    setting = settings_of(configs)
    rows = []
    for run in suite_runs:
        c = configs[str(run.resolve())]
        tags = {"run": run.name, "setting": setting[str(run.resolve())], "protocol": protocol(c),
                "task": (c.get("task") or {}).get("name"), "reading": c.get("reading", "paper"),
                "algo": (c.get("algo") or {}).get("name"), "variant": c.get("variant"), "seed": c.get("seed"),
                "observation": (c.get("task") or {}).get("observation", "paper")}
        for p in sorted((run / "suite").glob("*.json")):
            r = json.loads(p.read_text())
            lo, hi = r["success_ci"]
            rows.append({**tags, "set": p.stem, "hash": r["set"]["hash"], "trials": r["trials"],
                         **{k: r[k] for k in ROW_KEYS}, "success_lo": lo, "success_hi": hi})
    schema = {"run": pl.Utf8, "setting": pl.Utf8, "protocol": pl.Utf8, "task": pl.Utf8, "reading": pl.Utf8, "algo": pl.Utf8, "variant": pl.Utf8,
              "seed": pl.Int64, "observation": pl.Utf8, "set": pl.Utf8, "hash": pl.Utf8, "trials": pl.Int64,
              **{k: pl.Float64 for k in ROW_KEYS}, "success_lo": pl.Float64, "success_hi": pl.Float64}
    return pl.DataFrame(rows, schema=schema)


def protocol(c: dict) -> str:
    """Six hex digits of what a run was trained with, its seed, paths and the variant's own
    switches left out (``tools.load.setting_hash`` with the labelled options in): the same for
    improved and traditional runs of one setting. Pooling goes by the setting, not by this."""
    return setting_hash(c, labelled=True)


def _cell(v, digits=1) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def suite_summary(df: pl.DataFrame, baselines: dict) -> str:
    """Markdown: per policy and set, the success over seeds (mean, min–max, number of
    seeds), then one row per run with its Wilson interval; the baselines first."""
    sets = [s for s in _set_order(df, baselines)]
    lines = ["# The evaluation suite across runs", "",
             "Success % per set (500 seeded trials each unless said). Baselines need no training; "
             "policies: mean over seeds [min–max] (n seeds) of one task, training setting, algorithm and variant; "
             "runs are pooled only within one setting: the reading, then each option changed from its default "
             "(obstacle train placement, observation, critic LN, ups = updates per env step, episodes when not the "
             "task's budget), with #<hash> where runs of one label were trained otherwise in another way.", "",
             "| Policy | " + " | ".join(sets) + " |", "|---|" + "---|" * len(sets)]
    for key, label in BASELINE_NAMES.items():
        cells = [_cell(baselines[s]["controllers"][key]["success_pct"]) if s in baselines else "–" for s in sets]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if df.height:
        group = ["task", "setting", "algo", "variant"]  # (the observation is part of the setting)
        variant_order = {v: i for i, v in enumerate(VARIANT_ORDER)}

        def order(task, setting, algo, variant):
            return (str(task), setting_order(setting), ALGO_ORDER.get(algo, 9), str(algo),
                    variant_order.get(variant, 9), str(variant))

        for keys, g in sorted(df.group_by(group), key=lambda kv: order(*kv[0])):
            task, setting, algo, variant = keys
            cells = []
            for s in sets:
                v = g.filter(pl.col("set") == s)["success_pct"]
                cells.append("–" if v.len() == 0 else f"{v.mean():.1f} [{v.min():.1f}–{v.max():.1f}] ({v.len()})")
            lines.append(f"| {task} ({setting}) {algo} {variant} | " + " | ".join(cells) + " |")
        lines += ["", "## Per run", "", "Success % [Wilson 95 %] · collision % · timeout %; "
                  "steps over all trials / over successes.", "",
                  "| Run | Setting | Protocol | Set | Success % | Collision % | Timeout % | Avg reward | Avg steps "
                  "| Avg reward (succ.) | Avg steps (succ.) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        per_run = sorted(df.iter_rows(named=True), key=lambda r: (*order(r["task"], r["setting"], r["algo"], r["variant"]),
                                                                  r["seed"] if r["seed"] is not None else -1, r["set"]))
        for r in per_run:
            lines.append(f"| {r['run']} | {r['setting']} | {r['protocol']} | {r['set']} | {r['success_pct']:.1f} [{r['success_lo']:.1f}, {r['success_hi']:.1f}] "
                         f"| {r['collision_pct']:.1f} | {r['timeout_pct']:.1f} | {_cell(r['avg_reward'], 2)} | "
                         f"{_cell(r['avg_steps'])} | {_cell(r['avg_reward_success'], 2)} | {_cell(r['avg_steps_success'])} |")
    return "\n".join(lines) + "\n"


def _set_order(df: pl.DataFrame, baselines: dict) -> list[str]:
    from dynarm.task.suite import set_names

    known = set_names()
    present = set(df["set"].to_list()) | set(baselines)
    return [s for s in known if s in present] + sorted(present - set(known))


def write_suite(roots: list[str], out: Path, baselines_dir: Path) -> list[Path]:
    """``suite.md`` and ``suite.csv`` in ``out`` (nothing when no run or baseline has suite results)."""
    from dynarm.evaluate import load_baselines

    df = collect(roots)
    baselines = load_baselines(baselines_dir) if Path(baselines_dir).is_dir() else {}
    if not df.height and not baselines:
        return []
    out.mkdir(parents=True, exist_ok=True)
    (out / "suite.md").write_text(suite_summary(df, baselines))
    df.write_csv(out / "suite.csv", float_precision=3)
    return [out / "suite.md", out / "suite.csv"]


def baselines_markdown(baselines: dict) -> str:
    """The baselines per set: success, collision and timeout (Wilson 95 %) and steps."""
    lines = ["| Set | Controller | Success % | Collision % | Timeout % | Avg steps | Avg steps (succ.) |",
             "|---|---|---|---|---|---|---|"]
    for name, r in baselines.items():
        for key, label in BASELINE_NAMES.items():
            c = r["controllers"][key]
            rate = {k: f"{c[f'{k}_pct']:.1f} [{c[f'{k}_ci'][0]:.1f}, {c[f'{k}_ci'][1]:.1f}]"
                    for k in ("success", "collision", "timeout")}
            lines.append(f"| {name} | {label} | {rate['success']} | {rate['collision']} | {rate['timeout']} | "
                         f"{c['avg_steps']:.1f} | {_cell(c['avg_steps_success'])} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    import argparse

    from dynarm.evaluate import BASELINES_DIR, load_baselines

    p = argparse.ArgumentParser(description="Print the suite's results across runs (and the baselines).")
    p.add_argument("runs", nargs="*", default=["results/runs"], help="runs or folders of runs (default: results/runs)")
    p.add_argument("--baselines-dir", type=Path, default=BASELINES_DIR)
    p.add_argument("--baselines-only", action="store_true", help="the baselines' table alone, in more detail")
    a = p.parse_args(argv)
    baselines = load_baselines(a.baselines_dir) if a.baselines_dir.is_dir() else {}
    print(baselines_markdown(baselines) if a.baselines_only else suite_summary(collect(a.runs), baselines), end="")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
