"""Developer sessions: `nox -s tests`, `nox -s lint`, `nox -s analyze [-- run dirs...]`, `nox -s bench`.

Each session installs the project into its own virtual environment the way the README
does (CPU torch wheel first, so a plain `torch` requirement cannot pull a CUDA build;
override with DYNARM_TORCH="torch==X" or DYNARM_TORCH="" to keep what pip chooses).
"""

import os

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
