"""Developer sessions: `nox -s tests`, `nox -s lint`, `nox -s analyze [-- run dirs...]`, `nox -s bench`,
`nox -s mutants [-- mutant name globs]`.

Each session installs the project into its own virtual environment the way the README
does (CPU torch wheel first, so a plain `torch` requirement cannot pull a CUDA build;
override with DYNARM_TORCH="torch==X" or DYNARM_TORCH="" to keep what pip chooses).
"""

import json
import os
import shutil
from collections import Counter
from pathlib import Path

import nox

nox.options.sessions = ["tests"]
nox.options.reuse_existing_virtualenvs = True
TORCH = os.environ.get("DYNARM_TORCH", "torch==2.13.0")


def _install(session: nox.Session, extras: str = "") -> None:
    if TORCH:
        session.install(TORCH)
    session.install("-e", f".{extras}")


@nox.session
def tests(session: nox.Session) -> None:
    """The test suite (CPU, a few minutes)."""
    _install(session, "[test]")
    session.run("pytest", *session.posargs)


@nox.session
def analyze(session: nox.Session) -> None:
    """Tables and figures from recorded or exported runs: `nox -s analyze -- datasets/<run> ...` or
    `nox -s analyze -- results/runs` (the committed exports, no MCAP needed; default: all of datasets/);
    `--setting LABEL` keeps one training setting; `--force` sets an earlier analysis in --out aside (without it,
    one is refused); the Table 3 matrix's own command is in docs/experiments/matrix.md."""
    _install(session)
    session.run("python", "-m", "dynarm.tools.analyze", *session.posargs)


@nox.session
def bench(session: nox.Session) -> None:
    """Environment throughput next to ManiSkill's Empty-v1 (prints steps/s and the ratio)."""
    _install(session)
    session.run("python", "-m", "dynarm.bench", "env", *session.posargs)


@nox.session
def lint(session: nox.Session) -> None:
    """ruff over the package, the tools, the tests and this file (no project install needed)."""
    session.install("ruff>=0.6")
    session.run("ruff", "check", "dynarm", "tools", "tests", "noxfile.py", *session.posargs)


# The mutation check: mutmut 3 rather than cosmic-ray 8. cosmic-ray starts a fresh interpreter per
# mutant (importing torch alone takes seconds) and rewrites the sources in place; mutmut imports once,
# forks a worker per mutant and runs only the tests that executed the mutated function (recorded in one
# stats run), so the few hundred mutants below take minutes, not hours. Its limits, both covered
# otherwise: it mutates function bodies only (not module-level declarations such as the reward table's
# weights, which tests/test_reward_from_state.py pins by value), and it skips decorated functions other
# than static and class methods (ScenarioSet.digest, a property: tests/test_suite_digest.py).
MUTATED = (  # where a silent bug changes the science
    "dynarm/task/rewards.py",  # the reward terms, beta and the guidance rate
    "dynarm/task/guidance.py",  # the executed joint step
    "dynarm/task/kernels.py",  # the step math that feeds them
    "dynarm/task/geometry.py",  # d_obs, the table, start clearance
    "dynarm/task/suite.py",  # the evaluation suite's digest and scenario generator
    "dynarm/trial_stats.py",  # Table 3 and the Wilson intervals
    "dynarm/tools/stats.py",  # bootstrap, IQM, probability of improvement, convergence
)
MUTANT_TESTS = (  # the fast tests over those modules: pure math, no simulator, no recorded datasets
    "tests/test_task_parts.py", "tests/test_trial_stats.py",
    "tests/test_suite_digest.py", "tests/test_suite.py", "tests/test_stats_rliable.py",
    "tests/test_science_mutants.py", "tests/test_stats_frames.py",
)
# Tests in those files that build the simulated env or train (5 s to 5 min each here): left out, as
# the faster tests above cover the same functions by hand values (and so does the env-level
# tests/test_reward_from_state.py, left out whole).
MUTANT_SLOW_TESTS = (
    "test_per_trial_results_of_the_suite_agree_with_the_aggregates_and_meet_scene_by_scene",
    "test_between_fraction_mixes_the_paper_scene_with_placed_cylinders", "test_gym_ids_are_registered_once",
    "test_import_dynarm_loads_no_simulator",
    "test_varied_reading_varies_the_training_scenes_and_keeps_the_collision_penalty_whole",
    "test_bounded_r_avoid_is_the_paper_curve_rescaled_to_zero_at_d_b",
    "test_reachable_reading_sets_the_options_and_the_env_uses_them",
    "test_a_policy_exported_before_the_ensemble_networks_loads_as_the_same_function",
    "test_paper_reading_training_resets_are_unchanged_by_the_new_options",
)
MUTMUT = "mutmut==3.10.0"


@nox.session
def mutants(session: nox.Session) -> None:
    """Mutation check of the science modules (:data:`MUTATED`) against their fast tests; prints each
    surviving mutant's diff and, per module, the mutants tried, killed and surviving. Slow (see the
    README's developer section), so not part of the test suite or CI. `-- NAME_GLOB ...` runs only
    mutants whose names match (e.g. `"dynarm.task.rewards.*"`)."""
    scratch = _scratch_copy(session, "mutants-copy", MUTMUT)
    settings = {"source_paths": ["dynarm"], "only_mutate": list(MUTATED), "also_copy": ["results"],
                "process_isolation": "forkserver",
                "pytest_add_cli_args": ["-p", "no:cacheprovider", "-k", f"not ({' or '.join(MUTANT_SLOW_TESTS)})"],
                "pytest_add_cli_args_test_selection": list(MUTANT_TESTS)}
    (scratch / "pyproject.toml").write_text(Path("pyproject.toml").read_text() + "\n[tool.mutmut]\n"
                                             + "".join(f"{k} = {json.dumps(v)}\n" for k, v in settings.items()))
    session.chdir(scratch)
    session.run("mutmut", "run", "--max-children", str(min(4, os.cpu_count() or 1)), *session.posargs,
                env={"OMP_NUM_THREADS": "1"})
    tally, survivors = _mutant_tally(scratch / "mutants")
    for name in survivors:
        session.run("mutmut", "show", name, silent=False)
    session.log(f"{'module':<28} {'tried':>6} {'killed':>6} {'survived':>8} {'no test':>8}")
    for module in sorted(tally):
        t = tally[module]
        session.log(f"{module:<28} {t['tried']:>6} {t['killed']:>6} {t['survived']:>8} {t['no test']:>8}")
    session.log(f"{len(survivors)} surviving mutants" + (": " + " ".join(survivors) if survivors else ""))


def _scratch_copy(session: nox.Session, name: str, *extra: str) -> Path:
    """Install the project's dependencies (and ``extra``) without the project itself, and copy the
    package into a scratch folder ``name`` in the installed layout (tools/ as dynarm/tools, tasks/ as
    dynarm/task_configs), with the tests and the committed results some of them read. The tests then
    import the copy only: an editable install's finder would map dynarm.tools to the real tools/."""
    if TORCH:
        session.install(TORCH)
    session.install(".[test]", *extra)
    session.run("python", "-m", "pip", "uninstall", "-y", "-q", "dynarm")
    scratch = Path(session.create_tmp()).resolve() / name
    shutil.rmtree(scratch, ignore_errors=True)
    shutil.copytree("dynarm", scratch / "dynarm", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree("tools", scratch / "dynarm" / "tools", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree("tasks", scratch / "dynarm" / "task_configs")
    shutil.copytree("tests", scratch / "tests", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree("results", scratch / "results")
    return scratch


# One deliberate bug at a time, each where a silent change alters the science, against the tests that
# name the behaviour it breaks: `named`, the tests that once let it through, and `added`, the tests
# written to catch it. (what, file in the installed layout, text, its replacement, named, added)
SEEDED_BUGS = (
    ("R_target's sign flipped", "dynarm/task/rewards.py",
     "return (d_tar_prev - d_tar) * gain", "return (d_tar - d_tar_prev) * gain",
     ("tests/test_task.py::test_info_reward_is_the_blend_of_its_terms",
      "tests/test_task.py::test_variants_execute_and_reward_as_declared",
      "tests/test_task_parts.py::test_terms_batched_equal_the_single_term_functions"),
     ("tests/test_reward_from_state.py",)),
    ("beta = sigmoid (half the steepness)", "dynarm/task/rewards.py",
     "return (torch.tanh(k_o * (d_obs - d_b)) + 1.0) / 2.0", "return torch.sigmoid(k_o * (d_obs - d_b))",
     ("tests/test_task_kernels.py",), ("tests/test_reward_from_state.py",)),
    ("Wilson interval -> Clopper-Pearson", "dynarm/trial_stats.py", 'method="wilson"', 'method="exact"',
     ("tests/test_suite.py::test_table3_both_ways_and_wilson_intervals",),
     ("tests/test_trial_stats.py::test_table3_success_interval_is_wilsons",
      "tests/test_trial_stats.py::test_table3_timeout_interval_is_wilsons")),
    ("bootstrap 90 % instead of 95 %", "dynarm/tools/stats.py",
     "a = (1 - confidence) / 2\n    lo, hi = np.percentile(samples", "a = (1 - 0.90) / 2\n    lo, hi = np.percentile(samples",
     ("tests/test_tools.py::test_stratified_bootstrap_hand_computed",
      "tests/test_tools.py::test_aggregate_and_improvement_hand_computed"),
     ("tests/test_trial_stats.py::test_bootstrap_interval_is_95_percent",
      "tests/test_science_mutants.py::test_bootstrap_level_is_the_confidence")),
    ("suite digest hashes only the seed", "dynarm/task/suite.py",
     "hashlib.sha256(json.dumps(key, sort_keys=True)", 'hashlib.sha256(json.dumps({"seed": self.seed}, sort_keys=True)',
     ("tests/test_suite.py",), ("tests/test_suite_digest.py",)),
    ("registered MCAP schema: vectors one item too many", "dynarm/recording.py",
     '"minItems": n, "maxItems": n}', '"minItems": n + 1, "maxItems": n + 1}',
     ("tests/test_train.py::test_smoke_run_writes_a_complete_dataset", "tests/test_mcap_visual.py",
      "tests/test_tools.py::test_data_doc_lists_every_field"),
     ("tests/test_mcap_schemas.py",)),
    ("potential field without its look-ahead", "dynarm/task/field.py",
     "lookahead: float = 0.1", "lookahead: float = 0.0",
     ("tests/test_baselines.py::test_potential_field_solves_the_evaluation_scenarios",
      "tests/test_baselines.py::test_field_is_batched"),
     ("tests/test_baselines.py::test_field_look_ahead_is_what_solves_a_crossing_scene",)),
    ("evaluation cylinders wander", "dynarm/task/obstacles.py",
     "self.vel = torch.where(self.eval_mask[:, None, None], self.vel, vel)", "self.vel = vel",
     ("tests/test_task.py::test_eval_scenarios_are_fixed",),
     ("tests/test_task_parts.py::test_evaluation_obstacles_move_on_straight_lines",)),
)


@nox.session
def seeded_bugs(session: nox.Session) -> None:
    """Puts each of :data:`SEEDED_BUGS` into a scratch copy in turn and runs the tests that name it;
    prints, per bug, whether the `named` and the `added` tests catch it (a test fails). Checks first that
    all those tests pass without a bug. Slow (the named tests include whole runs: minutes), not in CI."""
    import subprocess

    scratch = _scratch_copy(session, "seeded-bugs-copy")
    # tools.datadoc finds docs/ beside the folder that holds tools/, here the copied package
    shutil.copytree("docs", scratch / "dynarm" / "docs")
    python = str(Path(session.bin) / "python")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def pytest(tests) -> tuple[int, str]:
        done = subprocess.run([python, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests], cwd=scratch,
                              env=env, capture_output=True, text=True)
        return done.returncode, (done.stdout.strip().splitlines() or [""])[-1]

    every = sorted({t for *_, named, added in SEEDED_BUGS for t in (*named, *added)})
    code, last = pytest(every)
    if code != 0:
        session.error(f"without a bug the tests do not pass ({last}): nothing to measure; see them with "
                      f"`cd {scratch} && python -m pytest {' '.join(every)}`")
    rows = []
    for what, file, text, bug, named, added in SEEDED_BUGS:
        path = scratch / file
        source = path.read_text()
        if source.count(text) != 1:
            rows.append((what, "the bug no longer applies: its text is not in " + file, ""))
            continue
        path.write_text(source.replace(text, bug))
        try:
            verdicts = []
            for tests in (named, added):
                code, last = pytest(tests)
                verdicts.append({0: "missed", 1: "caught"}.get(code, f"error (exit {code})") + f": {last}")
        finally:
            path.write_text(source)
        rows.append((what, *verdicts))
    session.log("| bug put in | tests that once let it through | tests added for it |")
    session.log("|---|---|---|")
    for row in rows:
        session.log("| " + " | ".join(row) + " |")


def _mutant_tally(mutants_dir: Path) -> tuple[dict[str, Counter], list[str]]:
    """Per module (dotted name): mutants tried (run against a covering test), killed, survived (a verdict
    other than killed: survived, timeout...), and "no test" (in a function none of the fast tests runs,
    so never tried); and the surviving mutants' names. From the exit codes mutmut keeps in
    ``<module>.py.meta`` (1 or 3: a test failed, killed; 33: no covering test; None: not run this time)."""
    tally: dict[str, Counter] = {}
    survivors = []
    for meta in sorted(mutants_dir.rglob("*.py.meta")):
        module = meta.relative_to(mutants_dir).with_suffix("").with_suffix("").as_posix().replace("/", ".")
        for name, code in json.loads(meta.read_text())["exit_code_by_key"].items():
            if code is None:
                continue
            t = tally.setdefault(module, Counter())
            if code == 33:
                t["no test"] += 1
                continue
            t["tried"] += 1
            if code in (1, 3):
                t["killed"] += 1
            else:
                t["survived"] += 1
                survivors.append(name)
    return tally, survivors
