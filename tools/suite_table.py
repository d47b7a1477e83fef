"""The suite's summary across runs: every run's results on every set of the evaluation suite
(``<run>/suite/<set>.json``, written by ``python -m dynarm.evaluate <run> --suite``), one
row per run, then per policy (task, training setting, algorithm, variant) over its seeds,
with the no-training baselines of the same sets beside them.

Runs pool only within one training setting, ``dynarm.tools.settings.setting_of`` as in every other
table: the reading, then each option changed from its default (``paper``, ``reachable``,
``paper, between, extended obs``, ``paper, ups 0.5``), plus `` #<6 hex>`` where runs of one
label were trained otherwise in another way. The per-run table also gives each run's
protocol: six hex digits of everything it was trained with but its seed, paths and the
variant's own switches (improved and traditional runs of one setting share it).

Scene by scene (:mod:`dynarm.head_to_head`): the summary across runs has, per policy, the
mean over seeds of the scenes only the policy / only a baseline succeeds in. Results from
before ``per_trial`` was recorded are left out with a note."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import polars as pl

from dynarm import cli
from dynarm.head_to_head import BASELINE_NAMES, H2H_BASELINES, H2H_KEYS, comparable, head_to_head
from dynarm.rundir import RunDirError, read_config

from .runs import find_runs
from .settings import setting_hash, setting_order, settings_of
from .tables import SETTING_NOTE, VARIANT_ORDER

ROW_KEYS = ("success_pct", "collision_pct", "timeout_pct", "avg_reward", "avg_steps", "avg_reward_success",
            "avg_steps_success")
ALGO_ORDER = {"sac": 0, "ddpg": 1}


def _run_dirs(roots: list[str]) -> list[Path]:
    """Run directories with suite results under ``roots`` (runs themselves or folders of runs, any
    depth), not counting what a command set aside (``set-aside-*/``: an earlier export, say)."""
    found = set()
    for root in roots:
        for p in Path(root).glob("**/suite/*.json"):
            if not any(part.startswith("set-aside-") for part in p.relative_to(root).parts):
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


def collect(roots: list[str], baselines: dict | None = None) -> pl.DataFrame:
    """One row per (run, set); with ``baselines`` ({set: baseline results}) also the run's
    :func:`~dynarm.head_to_head.head_to_head` against each of :data:`~dynarm.head_to_head.H2H_BASELINES` (``<baseline>_<key>``, null where
    the run's or the baseline's file has no ``per_trial`` or the scenes differ)."""
    from dynarm.evaluate import load_suite_results

    suite_runs = _run_dirs(roots)
    # The setting of each run among every run under roots (as dynarm.tools.load labels them), so a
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
        for name, r in load_suite_results(run).items():
            lo, hi = r["success_ci"]
            h2h = {}
            for base in H2H_BASELINES:
                versus = (baselines or {}).get(name, {})
                h = head_to_head(r, versus, base) if comparable(r, versus, base) is None else {}
                h2h.update({f"{base}_{k}": h.get(k) for k in H2H_KEYS})
            rows.append({**tags, "set": name, "hash": r["set"]["hash"], "trials": r["trials"],
                         **{k: r[k] for k in ROW_KEYS}, "success_lo": lo, "success_hi": hi,
                         "per_trial": "per_trial" in r, **h2h})
    schema = {"run": pl.Utf8, "setting": pl.Utf8, "protocol": pl.Utf8, "task": pl.Utf8, "reading": pl.Utf8, "algo": pl.Utf8, "variant": pl.Utf8,
              "seed": pl.Int64, "observation": pl.Utf8, "set": pl.Utf8, "hash": pl.Utf8, "trials": pl.Int64,
              **{k: pl.Float64 for k in ROW_KEYS}, "success_lo": pl.Float64, "success_hi": pl.Float64,
              "per_trial": pl.Boolean,
              **{f"{b}_{k}": pl.Float64 if k.startswith(("d_", "path_")) else pl.Int64 for b in H2H_BASELINES for k in H2H_KEYS}}
    return pl.DataFrame(rows, schema=schema)


def protocol(c: dict) -> str:
    """Six hex digits of what a run was trained with, its seed, paths and the variant's own
    switches left out (``dynarm.tools.settings.setting_hash`` with the labelled options in): the same for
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
             "policies: mean over seeds [min–max] (n seeds) of one task, training setting, algorithm and variant. "
             + SETTING_NOTE, "",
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

        lines += _over_seeds_rows(df, "success_pct", 1, sets, group, order)
        lines += ["", *_h2h_across_runs(df, baselines, sets, group, order)]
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


def _h2h_across_runs(df: pl.DataFrame, baselines: dict, sets: list[str], group: list[str], order) -> list[str]:
    """Per policy and set, the mean over seeds of the scenes only it / only the baseline
    succeeds in: one table per baseline of ``H2H_BASELINES``, then what was left out."""
    trials = df["trials"].unique().to_list()
    of = f" of {trials[0]}" if len(trials) == 1 else ""
    lines = ["## Scene by scene", "",
             f"Scenes{of} that only the policy / only the baseline succeeds in (trial i is the same scene for both), "
             "mean over the seeds with per-trial results (n seeds); per run, with the steps and path lengths where "
             "both succeed: `<run>/suite/summary.md`."]
    for base, label in H2H_BASELINES.items():
        have = df.filter(pl.col(f"{base}_both").is_not_null())
        if not have.height:  # no table without a row: the notes below say why
            continue
        lines += ["", f"| Policy vs {label} | " + " | ".join(sets) + " |", "|---|" + "---|" * len(sets)]
        for keys, g in sorted(have.group_by(group), key=lambda kv: order(*kv[0])):
            task, setting, algo, variant = keys
            cells = []
            for s in sets:
                h = g.filter(pl.col("set") == s)
                cells.append("–" if h.height == 0 else f"{h[f'{base}_only_policy'].mean():.1f} / "
                             f"{h[f'{base}_only_baseline'].mean():.1f} ({h.height})")
            lines.append(f"| {task} ({setting}) {algo} {variant} | " + " | ".join(cells) + " |")
    lines += _path_ratios(df, sets, group, order)
    old = sorted(set(df.filter(~pl.col("per_trial"))["run"].to_list()))
    if old:
        lines += ["", f"Left out, results from before per-trial outcomes were recorded ({len(old)} run(s), some sets "
                  "or all): " + ", ".join(old) + " (`python -m dynarm.evaluate <run> --suite --force` adds them)."]
    bare = [s for s in sets if s in baselines and any("per_trial" not in baselines[s]["controllers"].get(b, {})
                                                      for b in H2H_BASELINES)]
    if bare:
        lines += ["", f"No per-trial baseline results for {', '.join(bare)} "
                  "(`python -m dynarm.evaluate --baselines --suite --force` adds them)."]
    other = df.filter(pl.col("per_trial") & pl.col("set").is_in([s for s in baselines if s not in bare])
                      & pl.col("potential_field_both").is_null())
    if other.height:
        lines += ["", "Left out, not the baselines' scenes (another suite version or number of trials): "
                  + ", ".join(f"{r['run']} on {r['set']}" for r in other.iter_rows(named=True)) + "."]
    return lines


def _path_ratios(df: pl.DataFrame, sets: list[str], group: list[str], order) -> list[str]:
    """Per policy and set, its tip path against the potential field's where both succeed: the median
    over those scenes of policy ÷ field, then the mean over seeds [min–max] (n seeds)."""
    have = df.filter(pl.col("potential_field_path_ratio").is_not_null())
    if not have.height:
        return []
    lines = ["", "Tip path against the potential field's where both succeed: per run the median over those scenes "
             "of policy ÷ field (1.20 is 20 % longer), then the mean over seeds [min–max] (n seeds).", "",
             "| Policy: path ÷ potential field's | " + " | ".join(sets) + " |", "|---|" + "---|" * len(sets)]
    return lines + _over_seeds_rows(have, "potential_field_path_ratio", 2, sets, group, order)


def _over_seeds_rows(df: pl.DataFrame, column: str, digits: int, sets: list[str], group: list[str], order) -> list[str]:
    """One table row per policy (``group``, sorted by ``order``): per set, ``column``'s mean [min–max]
    (n seeds) over its runs, ``–`` where it has none."""
    rows = []
    for keys, g in sorted(df.group_by(group), key=lambda kv: order(*kv[0])):
        task, setting, algo, variant = keys
        cells = []
        for s in sets:
            v = g.filter(pl.col("set") == s)[column]
            cells.append("–" if v.len() == 0 else f"{v.mean():.{digits}f} [{v.min():.{digits}f}–{v.max():.{digits}f}] ({v.len()})")
        rows.append(f"| {task} ({setting}) {algo} {variant} | " + " | ".join(cells) + " |")
    return rows


def _set_order(df: pl.DataFrame, baselines: dict) -> list[str]:
    from dynarm.task.suite import set_names

    known = set_names()
    present = set(df["set"].to_list()) | set(baselines)
    return [s for s in known if s in present] + sorted(present - set(known))


SUITE_FILES = ("suite.md", "suite.csv")  # what write_suite writes into its out


def write_suite(roots: list[str], out: Path, baselines_dir: Path, settings: Iterable[str] | None = None) -> list[Path]:
    """``suite.md`` and ``suite.csv`` in ``out`` (nothing when no run or baseline has suite results);
    with ``settings``, only the runs of those training settings (labelled among all of ``roots``)."""
    from dynarm.evaluate import load_baselines

    baselines = load_baselines(baselines_dir) if Path(baselines_dir).is_dir() else {}
    df = collect(roots, baselines)
    if settings is not None and df.height:
        df = df.filter(pl.col("setting").is_in(list(settings)))
    if not df.height and not baselines:
        return []
    out.mkdir(parents=True, exist_ok=True)
    md, csv = (out / name for name in SUITE_FILES)
    md.write_text(suite_summary(df, baselines))
    # rows by run and set, not by where the runs were found: the file is the same whatever the folders' names
    df.sort(["run", "setting", "set"], maintain_order=True).write_csv(csv, float_precision=3)
    return [md, csv]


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


@cli.entry_point()
def main(argv: list[str] | None = None) -> int:
    from dynarm.evaluate import BASELINES_DIR, load_baselines

    p = cli.OneLineParser(prog="python -m dynarm.tools.suite_table",
                          description="Print the suite's results across runs (and the baselines).")
    p.add_argument("runs", nargs="*", default=["results/runs"], help="runs or folders of runs (default: results/runs)")
    p.add_argument("--baselines-dir", type=Path, default=BASELINES_DIR)
    p.add_argument("--baselines-only", action="store_true", help="the baselines' table alone, in more detail")
    a = p.parse_args(argv)
    baselines = load_baselines(a.baselines_dir) if a.baselines_dir.is_dir() else {}
    print(baselines_markdown(baselines) if a.baselines_only else suite_summary(collect(a.runs, baselines), baselines),
          end="")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
