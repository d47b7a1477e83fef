"""``python -m dynarm.tools.analyze [RUN_DIR_OR_GLOB ...] [--out results]`` — tables and figures.

Default runs: every run directory (one with ``config.yaml`` or ``mcap/``) under ``datasets/``.
Exported runs (``results/runs``, see dynarm.tools.export) are read from their CSVs and give the same
tables and figures, without the MCAP: ``python -m dynarm.tools.analyze results/runs``. Their
path figure can show only the first ``dynarm.tools.export.PATH_SCENARIOS`` scenarios
(``--scenario``); an export from before ``eval_trials.csv`` gives its training statistics
and figures only (a warning). Datasets and exports mix. Writes into ``--out`` (created;
if it holds any of these files already, refused unless ``--force``, which first moves every one
of them into ``<out>/set-aside-replaced-analysis-<time>/``; nothing else is touched):

* ``table3_paper.md/.csv``: its rows in the paper's own setting (trained on DynArmEnv2);
* ``table3.md/.csv`` (paper Table 3 layout, paper values beside ours), ``runs.md/.csv``,
  ``aggregate.md/.csv``, ``improvement.md/.csv`` (see dynarm.tools.tables);
* ``fig7_returns_<task>.png``, ``success_rate_<task>.png``, ``rate_beta_<task>.png``,
  ``fig9_paths_<task>_scenario<k>.png`` (see dynarm.tools.figures);
* ``suite.md/.csv``: every run's evaluation-suite results, per policy over seeds and per
  run, with the baselines (see dynarm.tools.suite_table);
* ``load_report.txt``: every file or run that could not be read, and every warning.

Runs are pooled only within one training setting (reading and changed options, e.g.
``paper, between``; ``dynarm.tools.settings.setting_of``), shown as each table's Setting column.
``--setting LABEL`` (repeatable) keeps only the runs of that setting, so that a protocol's
figures are not crowded by every ablation (the Table 3 matrix's settings and command:
docs/experiments/matrix.md).

Exit status: 0 all inputs read; 2 bad input: nothing to analyse or bad arguments (one
``error:`` line, nothing written), or results written but some inputs could not be read
(listed, one line each: a damaged MCAP file or exported CSV, or a run directory whose
``config.yaml`` or checkpoint is broken — its data are still analysed, with the config stored
in its MCAP); 1 an unexpected failure (one ``error:`` line; ``--debug`` or ``DYNARM_DEBUG=1``
shows the traceback).
"""

from __future__ import annotations

import dataclasses
import sys
import warnings
from pathlib import Path

import polars as pl
import torch

from dynarm import cli, rundir
from dynarm.scene_msgs import scene_task_config

from .figures import FIGURE_FILES, path_figures, training_figures
from .load import Dataset, load
from .mcap_file import TABLES, LoadError
from .stats import ConvergenceParams, aggregate, improvement, run_stats
from .suite_table import SUITE_FILES, write_suite
from .tables import TABLE_FILES, write_tables

REPORT_FILE = "load_report.txt"


def earlier_output(out: Path) -> list[Path]:
    """The files in ``out`` that an analysis writes (of any task or scenario), there already."""
    names = (*TABLE_FILES, *SUITE_FILES, REPORT_FILE, *(f.format(task="*", k="*") for f in FIGURE_FILES.values()))
    return sorted({p for name in names for p in Path(out).glob(name) if p.is_file()})


def only_settings(ds: Dataset, settings: set[str]) -> Dataset:
    """``ds`` with only the runs of ``settings`` (their labels given among all of ``ds``'s runs)."""
    keep = [n for n, i in ds.infos.items() if i.setting in settings]

    def rows(df: pl.DataFrame) -> pl.DataFrame:
        return df.filter(pl.col("run").is_in(keep)) if "run" in df.columns else df

    return dataclasses.replace(ds, runs=rows(ds.runs), steps=rows(ds.steps), episodes=rows(ds.episodes),
                               metrics=rows(ds.metrics), infos={n: ds.infos[n] for n in keep})


@cli.entry_point(bad_input=(LoadError,))
def main(argv: list[str] | None = None) -> int:
    torch.set_num_threads(1)  # only a few forward kinematics; leave the cores to training
    ap = cli.OneLineParser(prog="python -m dynarm.tools.analyze", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="*", default=["datasets"],
                    help="run directories, directories holding runs, or globs (default: datasets)")
    ap.add_argument("--out", default="results", type=Path, help="output directory (default: results)")
    ap.add_argument("--scenario", type=int, default=None,
                    help="evaluation scenario for the path figure (default: smallest one all policies have)")
    ap.add_argument("--window", type=int, default=ConvergenceParams.window,
                    help=f"smoothing window, episodes (default {ConvergenceParams.window})")
    ap.add_argument("--band", type=float, default=ConvergenceParams.band,
                    help=f"convergence band, fraction of the smoothed range (default {ConvergenceParams.band})")
    ap.add_argument("--reps", type=int, default=2000, help="bootstrap resamples (default 2000)")
    ap.add_argument("--seed", type=int, default=0, help="bootstrap generator seed (default 0)")
    ap.add_argument("--no-cache", action="store_true", help="decode MCAP files without the parquet cache")
    ap.add_argument("--baselines-dir", type=Path, default=Path("results/suite/baselines"),
                    help="the suite's baseline results (default: results/suite/baselines)")
    ap.add_argument("--setting", action="append", default=None, metavar="LABEL",
                    help="only the runs of this training setting, as the tables' Setting column labels it "
                         "(e.g. varied); repeat for several (default: every run)")
    ap.add_argument("--force", action="store_true",
                    help="set aside the tables and figures an earlier analysis wrote into --out, and write anew")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    if args.window < 1 or not (0 < args.band < 1) or args.reps < 1:
        raise cli.BadInput("--window must be >= 1, --band in (0, 1), --reps >= 1")
    earlier = earlier_output(args.out)
    if earlier and not args.force:  # before the work: a refusal costs nothing
        raise cli.BadInput(f"{args.out} holds an earlier analysis ({', '.join(p.name for p in earlier[:3])}"
                           + (f" and {len(earlier) - 3} more" if len(earlier) > 3 else "")
                           + "); --force sets it aside and writes anew, or choose another --out")
    params = ConvergenceParams(window=args.window, band=args.band)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # load() collects the same messages; printed below
        # Training steps are the bulk of a run and no statistic needs them: leave them out.
        ds = load(args.runs, tables={"train": ["episodes", "metrics"], "eval": list(TABLES)},
                  use_cache=not args.no_cache, progress=not args.quiet)
    if not ds.infos and ds.errors:  # run directories, none readable: say why (the first), write nothing
        raise cli.BadInput(f"no readable run in {', '.join(args.runs)}: {ds.errors[0]}"
                           + (f" (and {len(ds.errors) - 1} more)" if len(ds.errors) > 1 else ""))
    if not ds.infos:
        raise cli.BadInput("no run directories found in " + ", ".join(args.runs)
                            + " (a run directory has config.yaml or mcap/; train one with python -m dynarm.train)")
    if args.setting:
        known = sorted({i.setting for i in ds.infos.values() if i.setting})
        missing = [s for s in args.setting if s not in known]
        if missing:
            raise cli.BadInput(f"no run has the setting {missing[0]!r}; the settings here: {'; '.join(known)}")
        ds = only_settings(ds, set(args.setting))
    rundir.set_aside(earlier, "replaced-analysis")  # the inputs are readable: the old output makes way
    # The suite's results are small JSON files, in datasets and in exported runs alike.
    suite_written = write_suite(args.runs, args.out, args.baselines_dir, args.setting)
    for e in ds.errors:
        print(f"error: {e}", file=sys.stderr)
    for w in ds.warnings:
        print(f"warning: {w}", file=sys.stderr)
    # Run directories holding suite results only (no MCAP, no exported CSVs): still a result.
    if ds.episodes.height == 0 and ds.steps.height == 0 and suite_written:
        print("analysed the suite results only (no recordings); wrote:\n" + "\n".join(f"  {p}" for p in suite_written))
        return 0
    if ds.episodes.height == 0 and ds.steps.height == 0:
        cli.print_error("nothing to analyse: no readable recordings in " + ", ".join(args.runs))
        return cli.BAD_INPUT

    per_run, notes = run_stats(ds, params)
    for n in notes:
        print(f"note: {n}", file=sys.stderr)
    agg = aggregate(per_run, reps=args.reps, seed=args.seed)
    poi = improvement(per_run, reps=args.reps, seed=args.seed)

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    written = suite_written + write_tables(per_run, agg, poi, out, params, args.reps)
    written += training_figures(ds.episodes, out, params)
    ev_steps = ds.steps.filter(pl.col("split") == "eval")
    if ev_steps.height:
        radius = {name: (scene_task_config(info.config, "eval").get("obstacles") or {}).get("radius")
                  for name, info in ds.infos.items()}
        written += path_figures(ev_steps, ds.episodes.filter(pl.col("split") == "eval"), out, args.scenario, radius,
                                {name: info.eval_task for name, info in ds.infos.items()})
    report = out / REPORT_FILE
    lines = [f"runs: {len(ds.infos)} ({', '.join(sorted(ds.infos))})"]
    lines += [f"error: {e}" for e in ds.errors] + [f"warning: {w}" for w in ds.warnings] + [f"note: {n}" for n in notes]
    report.write_text("\n".join(lines) + "\n")
    written.append(report)

    no_eval = per_run.filter(pl.col("n_trials") == 0)["run"].to_list()
    if no_eval:
        print(f"note: no evaluation recorded for {', '.join(no_eval)} (training figures only)", file=sys.stderr)
    print(f"analysed {len(ds.infos)} run(s); wrote:")
    for p in written:
        print(f"  {p}")
    return 2 if ds.errors else 0


if __name__ == "__main__":
    sys.exit(main())
