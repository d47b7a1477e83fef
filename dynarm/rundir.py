"""A run directory on disk: its ``config.yaml`` (what a run config holds, its identity and
diff), its checkpoints and trained agent, its one writer's lock, and setting recorded files aside.

Every way a run directory can be broken — a missing, truncated or corrupt file, a
``config.yaml`` that is not YAML, not a mapping, not a dynarm run config, or has missing
keys or wrong types — is a :class:`RunDirError` with a one-line message; every entry point
prints it as ``error: ...`` and exits with status 2. Nothing here deletes recorded data:
files are written atomically (temporary name, then rename) and old recordings are moved
aside, never removed.

    <run>/config.yaml                 the resolved config (``eval.task_config``: the scenario definition)
    <run>/checkpoints/latest.pt       every checkpoint_every episodes: format, config identity, full state
    <run>/checkpoints/final_agent.pt  the trained agent's state dict
    <run>/mcap/{train,eval}-NNNNN.mcap
    <run>/.writer.lock, .writer.pid   held by the one process writing the run (:func:`writer`)
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
import sys
import time
import zipfile
from contextlib import contextmanager
from pathlib import Path

import torch
import yaml

from dynarm.config import (
    ALGO_CONFIGS,
    ConfigError,
    available_tasks,
    check_setting,
    check_task,
    execution_switches,
    load_task_config,
    migrate,
)
from dynarm.config import check_settings as _check_schema

CHECKPOINT_FORMAT = 1
CHECKPOINT_KEYS = ("agent", "buffer", "gen", "env_rng", "episodes_done", "global_step", "updates", "update_credit",
                   "wall_time", "file_index")
# Keys that may differ between an interrupted run and its resumption (config_version: how the
# file is laid out, not what the run is).
RESUME_FREE = ("resume", "progress", "torch_threads", "run_dir", "out_dir", "config_version")


class RunDirError(ConfigError):
    """A run directory (or a file in it) that cannot be used; the message is one line."""


def one_line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text[:200]}{'...' if len(text) > 200 else ''}"


# ---------------------------------------------------------------------------- the run config
def _get(c: dict, dotted: str):
    node = c
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ConfigError(f"the config has no key {dotted}")
        node = node[part]
    return node


def check_settings(c: dict) -> None:
    """The run's own settings (everything but ``task`` and ``algo``: dynarm.config.RunSettings),
    and that this machine has the CUDA device they ask for; ConfigError if one is bad."""
    _check_schema(c)
    if c["sim_backend"] == "physx_cuda" and not torch.cuda.is_available():
        raise ConfigError("sim_backend=physx_cuda needs a CUDA device, and torch sees none")
    if c["device"] == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device=cuda but torch sees no CUDA device")


def eval_task_config(c: dict) -> dict:
    """The evaluation scenario definition: eval.task's config with the run's execution switches
    and its reward (an evaluation reports the return the run was trained to earn)."""
    task = load_task_config(c["eval"]["task"])
    for k in (*execution_switches(), "reward"):
        task[k] = copy.deepcopy(c["task"][k])
    return task


def check_config(c: dict) -> None:
    """A whole resolved run config, as written to config.yaml; ConfigError if anything is bad."""
    from dynarm.algos import algo_config

    check_settings(c)
    check_task(c["task"], "task")
    check_task(_get(c, "eval.task_config"), "eval.task_config")
    if c["eval"]["task_config"]["name"] != c["eval"]["task"]:
        raise ConfigError(f"eval.task_config is not the config of eval.task {c['eval']['task']}")
    algo = _get(c, "algo")
    if not isinstance(algo, dict) or not isinstance(algo.get("name"), str):
        raise ConfigError("algo must be a mapping with a name")
    algo_config(algo["name"], {k: v for k, v in algo.items() if k != "name"})


def config_identity(c: dict) -> str:
    """Hash of everything that determines the run (checkpoints carry it)."""
    core = {k: v for k, v in c.items() if k not in RESUME_FREE}
    return hashlib.sha256(json.dumps(core, sort_keys=True).encode()).hexdigest()[:16]


def config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Keys whose values differ, as ``key: a (run) vs b (now)`` lines (resume-free keys left out)."""
    out = []
    for k in sorted(set(a) | set(b)):
        if not prefix and k in RESUME_FREE:
            continue
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} (run) vs {vb!r} (now)")
    return out


# What names a run (the analysis tools need no more).
IDENTITY = ("task.name", "algo.name", "variant", "seed")


def read_config(run_dir: Path, *, filled: bool = True) -> dict:
    """``config.yaml`` as a mapping that names a dynarm run (the IDENTITY keys); RunDirError
    otherwise. ``filled``: as this dynarm writes a run config (dynarm.config.migrate: the keys
    added since an older run was recorded set to what that run did); ``False``: as the trainer
    wrote it, whose :func:`config_identity` its checkpoints carry."""
    path = Path(run_dir) / "config.yaml"
    if not Path(run_dir).is_dir():
        raise RunDirError(f"{run_dir}: no such run directory")
    if not path.is_file():
        raise RunDirError(f"{run_dir} is not a run directory (no config.yaml)")
    try:
        c = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError, OSError) as e:
        raise RunDirError(f"{path}: not readable YAML ({one_line(e)})") from None
    if not isinstance(c, dict):
        raise RunDirError(f"{path}: not a mapping (a run config is key: value pairs)")
    if not any(k in c for k in ("task", "algo", "variant", "seed")):
        raise RunDirError(f"{path}: not a dynarm run config (no task, algo, variant or seed)")
    try:
        for key in IDENTITY:
            v = _get(c, key)
            if key.endswith(".name"):
                known = available_tasks() if key == "task.name" else list(ALGO_CONFIGS)
                if v not in known:  # every entry point refuses what training refuses
                    raise ConfigError(f"{key}={v!r} is not one of {', '.join(known)}")
            else:
                check_setting(key, v)
        return migrate(c) if filled else c
    except ConfigError as e:
        raise RunDirError(f"{path}: {e}") from None



def load_config(run_dir: Path) -> dict:
    """``config.yaml``, checked whole (every key a run reads, with its type and range)."""
    c = read_config(run_dir)
    try:
        check_config(c)
    except ConfigError as e:
        raise RunDirError(f"{Path(run_dir) / 'config.yaml'}: {e}") from None
    return c


def write_config(run_dir: Path, c: dict) -> None:
    write_text(Path(run_dir) / "config.yaml", yaml.safe_dump(c, sort_keys=False))


# ---------------------------------------------------------------------------- checkpoints and the agent
def _atomic(path: Path, write) -> None:
    """``write(tmp)``, then rename it to ``path``: a crash, a signal or a refused write (a full
    disk, a file-size limit: an OSError naming ``path``) leaves the previous file whole."""
    from dynarm.cli import signals_deferred

    tmp = path.with_name(path.name + ".tmp")
    try:
        with signals_deferred():
            write(tmp)
            os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise OSError(e.errno, e.strerror, str(path)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: Path, text: str) -> None:
    """``path.write_text(text)``, atomically (:func:`_atomic`): results a reader may be opening,
    or a write the machine refuses, never leave a half-written file."""
    _atomic(Path(path), lambda tmp: tmp.write_text(text))


def _torch_save(obj, path: Path) -> None:
    """``torch.save`` into a file object: torch reports a failed write as a RuntimeError, the
    file object's own OSError (ENOSPC, EFBIG) as its context, which this raises instead."""
    with open(path, "wb") as f:
        try:
            torch.save(obj, f)
        except RuntimeError as e:
            if isinstance(e.__context__, OSError):
                raise e.__context__ from None
            raise


def _torch_load(path: Path):
    if not path.is_file():
        raise RunDirError(f"{path}: missing")
    if why := _intact(path):  # torch.load does not check the CRCs of tensor data
        raise RunDirError(why)
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated, corrupt, not a torch file, or objects weights_only refuses
        raise RunDirError(f"cannot read checkpoint {path}: {one_line(e)}") from None


@contextmanager
def reading(path: Path):
    """Turn a failure to load a file's contents into objects into a one-line RunDirError."""
    try:
        yield
    except RunDirError:
        raise
    except Exception as e:
        raise RunDirError(f"{path} does not fit this run: {one_line(e)}") from None


def save_checkpoint(path: Path, identity: str, **state) -> None:
    _atomic(path, lambda tmp: _torch_save(dict(format=CHECKPOINT_FORMAT, config_identity=identity, **state), tmp))


def run_identities(run_dir: Path, c: dict) -> frozenset[str]:
    """The config identities a checkpoint of the run in ``run_dir`` with config ``c`` may carry:
    ``c``'s, and that of its ``config.yaml`` as written — a run recorded before a later option
    was added (and migrated to ``c``, the same training) carries the latter."""
    return frozenset({config_identity(c), config_identity(read_config(run_dir, filled=False))})


def load_checkpoint(path: Path, identity: str | frozenset[str]) -> dict:
    """The checkpoint at ``path``, checked: its format, its keys, and that its config identity is
    ``identity`` (or one of them)."""
    identities = {identity} if isinstance(identity, str) else set(identity)
    state = _torch_load(path)
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        got = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise RunDirError(f"checkpoint {path} has format {got!r}, expected {CHECKPOINT_FORMAT}")
    if state.get("config_identity") not in identities:
        raise RunDirError(f"checkpoint {path} is from a different config "
                          f"(identity {state.get('config_identity')} != {' or '.join(sorted(identities))})")
    missing = [k for k in CHECKPOINT_KEYS if k not in state]
    if missing:
        raise RunDirError(f"checkpoint {path} lacks {', '.join(missing)}")
    return state


def save_agent(run_dir: Path, agent) -> None:
    _atomic(Path(run_dir) / "checkpoints" / "final_agent.pt", lambda tmp: _torch_save(agent.state_dict(), tmp))


def load_agent(run_dir: Path, c: dict, obs_dim: int, device: torch.device):
    """The run's trained agent, built to act (``learner=False``: evaluation, watching): ``final_agent.pt``, or
    the agent in ``latest.pt`` if training did not finish, or (an exported run, ``results/runs/<run>``) the
    policy in ``policy.pt`` (an agent whose actor alone is trained: it acts, it cannot go on learning)."""
    from dynarm.algos import make_algo

    ckpt = Path(run_dir) / "checkpoints"
    path = ckpt / "final_agent.pt"
    if path.exists():
        state = _torch_load(path)
    elif (ckpt / "latest.pt").exists():
        path = ckpt / "latest.pt"
        state = load_checkpoint(path, run_identities(run_dir, c))["agent"]
    elif (Path(run_dir) / POLICY_FILE).exists():
        return load_policy(Path(run_dir) / POLICY_FILE, device=device)
    else:
        raise RunDirError(f"{run_dir} has no trained agent (checkpoints/final_agent.pt or latest.pt, or {POLICY_FILE})")
    agent = make_algo(c["algo"]["name"], obs_dim, 6, {k: v for k, v in c["algo"].items() if k != "name"},
                      device=device, seed=c["seed"], learner=False)
    with reading(path):
        agent.load_state_dict(state)
    return agent


POLICY_FILE = "policy.pt"  # an exported run's actor: {"algo": the algo config, "observation": mode, "actor": weights}


def load_policy(path: Path, device: torch.device | str = "cpu"):
    """A shipped policy (``policy.pt``, or an exported run directory holding one): an agent
    whose ``act(obs, deterministic=True)`` maps (N, obs_dim) observations to actions in [-1, 1]."""
    from dynarm.algos import make_algo
    from dynarm.task import OBS_DIMS

    path = Path(path)
    if path.is_dir():
        path = path / POLICY_FILE
    policy = _torch_load(path)
    if not isinstance(policy, dict) or not {"algo", "observation", "actor"} <= set(policy):
        raise RunDirError(f"{path}: not a dynarm policy (needs algo, observation and actor)")
    algo = policy["algo"]
    if not isinstance(algo, dict) or policy["observation"] not in OBS_DIMS:
        raise RunDirError(f"{path}: not a dynarm policy (bad algo or observation)")
    with reading(path):
        agent = make_algo(algo["name"], OBS_DIMS[policy["observation"]], 6,
                          {k: v for k, v in algo.items() if k != "name"}, device=torch.device(device), seed=0,
                          learner=False)
        agent.actor.load_state_dict(_ensemble_layout(policy["actor"]))
    return agent


def _ensemble_layout(actor: dict) -> dict:
    """An actor state dict in today's layout (stacked ``weights.i`` (1, in, out), ``biases.i``);
    SAC actors exported before the ensemble networks (``trunk.{0,2}``, ``mean``, ``log_std``
    nn.Linear layers) are converted: the same function, the mean rows before the log-std rows."""
    if "trunk.0.weight" not in actor:
        return actor
    layers = [(actor[f"trunk.{i}.weight"], actor[f"trunk.{i}.bias"]) for i in range(0, 2 * len(actor), 2)
              if f"trunk.{i}.weight" in actor]
    layers.append((torch.cat([actor["mean.weight"], actor["log_std.weight"]]), torch.cat([actor["mean.bias"], actor["log_std.bias"]])))
    out = {}
    for i, (w, b) in enumerate(layers):
        out[f"weights.{i}"] = w.T[None].contiguous()
        out[f"biases.{i}"] = b[None, None].contiguous()
    return out


def _intact(path: Path) -> str | None:
    """Why a torch checkpoint file is damaged (its zip directory and CRCs), without unpickling it."""
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        return f"cannot read checkpoint {path}: truncated or corrupt ({one_line(e)})"
    return f"cannot read checkpoint {path}: corrupt (bad CRC in {bad})" if bad else None


def source_commit() -> str:
    """The commit of the dynarm source this process runs (``git rev-parse HEAD`` of its
    checkout, with ``-dirty`` when tracked files differ from it), or ``unknown`` outside a
    git checkout (an installed wheel)."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        # this very source tracked (not, say, a wheel installed in a venv inside some checkout)
        subprocess.run(["git", "-C", str(root), "ls-files", "--error-unmatch", "dynarm/__init__.py"],
                       capture_output=True, timeout=10, check=True)
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "diff", "--quiet", "HEAD", "--", "dynarm", "tasks"],
                               capture_output=True, timeout=10).returncode != 0
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "") if head else "unknown"


def write_commit(run_dir: Path) -> None:
    """``<run>/commit.txt``: the commit a run started on (see :func:`source_commit`)."""
    _atomic(Path(run_dir) / "commit.txt", lambda p: p.write_text(source_commit() + "\n"))


def started_commit(run_dir: Path) -> str:
    """The commit ``<run>/commit.txt`` says the run started on ("" without one)."""
    path = Path(run_dir) / "commit.txt"
    return path.read_text().strip() if path.is_file() else ""


def evaluated(run_dir: Path) -> bool:
    """Whether the run's evaluation finished: ``dynarm.evaluate`` writes ``eval/results.json`` after its last trial."""
    return (Path(run_dir) / "eval" / "results.json").is_file()


def record_resume(run_dir: Path, episode: int) -> str | None:
    """Append ``episode <e>: <commit>`` to ``<run>/resumed.txt``: the commit each resume runs on, beside
    ``commit.txt``'s commit it started on. Returns a note when the two differ (new code goes on with the run)."""
    run_dir = Path(run_dir)
    now, started = source_commit(), started_commit(run_dir) or "unknown"
    with open(run_dir / "resumed.txt", "a") as f:
        f.write(f"episode {episode}: {now}\n")
    if now == started:
        return None
    return f"note: {run_dir.name} started on {started} and goes on from episode {episode} on {now} (resumed.txt)"


def problems(run_dir: Path) -> list[str]:
    """What is broken in the files a run directory holds (a missing file is not a problem here:
    each entry point asks for the files it needs). Cheap: checkpoints are not unpickled."""
    run_dir = Path(run_dir)
    out = []
    if (run_dir / "config.yaml").exists():
        try:
            read_config(run_dir)
        except RunDirError as e:
            out.append(str(e))
    for name in ("latest.pt", "final_agent.pt"):
        path = run_dir / "checkpoints" / name
        if path.exists() and (why := _intact(path)):
            out.append(why)
    return out


def check_files(run_dir: Path) -> None:
    """RunDirError for the first of :func:`problems`."""
    found = problems(run_dir)
    if found:
        raise RunDirError(found[0])


# ---------------------------------------------------------------------------- recorded files
def set_aside(files: list[Path], why: str, *, force: bool = True, under: Path | None = None) -> Path | None:
    """Move written files (or directories) into a new ``set-aside-<why>-<time>/`` in ``under``
    (default: the first one's folder) instead of deleting or overwriting them; the folder, or
    None when ``files`` is empty. ``force=False``: refuse instead (a RunDirError naming them,
    pointing at ``--force``), so that a command never replaces what an earlier one wrote."""
    files = [Path(p) for p in files]
    if not files:
        return None
    if not force:
        names = ", ".join(str(p) for p in files[:3]) + (f" and {len(files) - 3} more" if len(files) > 3 else "")
        raise RunDirError(f"{names} {'exists' if len(files) == 1 else 'exist'}; --force sets "
                          f"{'it' if len(files) == 1 else 'them'} aside ({why}) and writes anew")
    stem = Path(under if under is not None else files[0].parent) / f"set-aside-{why}-{time.strftime('%Y%m%d-%H%M%S')}"
    dest, k = stem, 1
    while dest.exists():  # never move a file onto an earlier set-aside one
        k += 1
        dest = stem.with_name(f"{stem.name}-{k}")
    dest.mkdir(parents=True)
    for p in files:
        shutil.move(str(p), dest / p.name)
    print(f"note: moved {len(files)} file(s) to {dest} ({why})", file=sys.stderr)
    return dest


# ---------------------------------------------------------------------------- one writer per run
LOCK_FILE, PID_FILE = ".writer.lock", ".writer.pid"
_held: dict[Path, int] = {}  # run directories this process holds, and how deep


class RunDirBusy(RunDirError):
    """Another process is writing the run directory."""


def writer_files(run_dir: Path) -> list[Path]:
    """The files of a run directory that are not the run's: the writer's lock and pid file."""
    return [Path(run_dir) / name for name in (LOCK_FILE, PID_FILE)]


def holds_files(run_dir: Path) -> bool:
    """Whether ``run_dir`` exists and holds anything besides :func:`writer_files`."""
    skip = {p.name for p in writer_files(run_dir)}
    return Path(run_dir).is_dir() and any(p.name not in skip for p in Path(run_dir).iterdir())


@contextmanager
def writer(run_dir: Path, *, make: bool = True):
    """Hold ``run_dir`` as its one writer (train, resume, evaluate): an exclusive lock on
    ``<run>/.writer.lock`` and this pid in ``.writer.pid``, both removed when the block ends.
    Another process holding it: :class:`RunDirBusy` at once, naming its pid. The lock is the
    kernel's (flock, through the ``filelock`` package), so a holder that dies, even by ``kill -9``,
    lets it go and the next writer takes it. ``make``: a run directory that does not exist is made
    (its writability checked before any work) and, if the block leaves it empty, removed again, so
    a refused or failed start changes nothing on disk; else it is a RunDirError. Re-entrant
    within a process."""
    from filelock import FileLock, Timeout

    run_dir = Path(run_dir)
    key = run_dir.resolve()
    if key in _held:
        _held[key] += 1
        try:
            yield
        finally:
            _held[key] -= 1
        return
    if not make and not run_dir.is_dir():
        raise RunDirError(f"{run_dir}: no such run directory")
    made = [p for p in (run_dir, *run_dir.parents) if not p.exists()]
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunDirError(f"{run_dir}: cannot make the run directory here ({e.strerror})") from None
    lock_path, pid_path = writer_files(run_dir)
    # No soft-lock fallback: a soft lock outlives a killed holder; flock does not.
    lock = FileLock(lock_path, timeout=0, fallback_to_soft=False)
    try:
        lock.acquire()
    except Timeout:
        try:
            pid = pid_path.read_text().strip() or "?"
        except OSError:
            pid = "?"
        raise RunDirBusy(f"{run_dir} is being written by process {pid} (train, resume or evaluate); "
                         "wait for it to end, or stop it") from None
    except OSError as e:
        _remove_if_empty(run_dir, made)
        raise RunDirError(f"{run_dir}: cannot write here ({e.strerror})") from None
    _held[key] = 1
    try:
        try:
            _atomic(pid_path, lambda tmp: tmp.write_text(f"{os.getpid()}\n"))
        except OSError as e:
            raise RunDirError(f"{run_dir}: cannot write here ({e.strerror})") from None
        yield
    finally:
        del _held[key]
        pid_path.unlink(missing_ok=True)
        lock_path.unlink(missing_ok=True)  # (before the release: a process that opens it next makes a new one)
        lock.release()
        _remove_if_empty(run_dir, made)


def _remove_if_empty(run_dir: Path, made: list[Path]) -> None:
    """Remove the directories of ``made`` (those :func:`writer` made, deepest first) left empty."""
    for p in made:
        try:
            p.rmdir()
        except OSError:
            return
