"""Train one of the paper's variants, evaluate it, and leave a self-describing dataset.

    python -m dynarm.train task=DynArmEnv2 algo=sac variant=improved seed=0 [episodes=N]
    python -m dynarm.train -m seed=0,1,2 variant=improved,traditional     # a sweep
    python -m dynarm.train task=DynArmEnv1 seed=0 resume=true             # continue a run
    python -m dynarm.train task=DynArmEnv2 'seeds=[0,1,2,3,4]'            # five runs side by side

Reads top to bottom: config -> run directory -> env, agent, buffer -> the loop (act,
step, store, update, record, reset) -> checkpoints -> evaluation. The guidance ``rate``
comes from the count of completed training episodes, ``ln(e + 1) / ln(E + 1)``; the buffer
stores the policy's own action ``a_t`` whatever was executed.

``seeds=[k, ...]`` trains several runs in one process (:func:`train_group`): each its own env,
buffer, generators and run directory, exactly those of ``seed=k`` alone, their agents updated as
one (:class:`dynarm.algos.base.AgentGroup`) so that an update's per-operation overhead is paid once
for all. A run setting rather than a grouping of a ``-m seed=...`` sweep's jobs: Hydra's launchers
run each job on its own, and grouping them would take a launcher of our own; a sweep over
``seeds`` lists (``-m 'seeds=[0,1],[2,3]'``) groups as it is told. A single run is a group of one,
so there is one code path; the loop reads per run, the update is the group's.

One process writes a run directory at a time (:func:`dynarm.rundir.writer`). Ctrl-C, SIGTERM and
a write the machine refuses (a full disk, a file-size limit) end with one line saying where the
run stopped and its last checkpoint; the MCAP file is closed, the checkpoint whole, and
``resume=true`` goes on from it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import math
import os
import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from dynarm import cli, config, rundir
from dynarm.config import ConfigError
from dynarm.records import ALGO_METRICS
from dynarm.variants import switches

# The run settings' defaults and the tasks (tasks/ over the schema's base task) as Hydra configs.
config.register()


def resolve_config(cfg: DictConfig, overrides_name: str = "") -> dict:
    """The validated plain-dict run config (what config.yaml holds); ConfigError if bad.

    ``overrides_name``: the command line's other overrides (Hydra's ``override_dirname``); a
    hash of it ends the run directory's name, so runs differing in any of them never share one.
    """
    try:
        c = OmegaConf.to_container(cfg, resolve=True)
    except Exception as e:  # interpolation errors and the like
        raise ConfigError(f"bad config: {e}") from None
    c.pop("hydra", None)
    if c.pop("seeds", None) is not None:
        raise ConfigError("seeds=[...] stands for several runs: resolve_configs gives each one's config")
    c = {"config_version": config.CONFIG_VERSION, **c}  # the layout this dynarm writes (config.migrate)
    rundir.check_settings(c)
    if c["device"] == "auto":
        c["device"] = "cuda" if c["sim_backend"] == "physx_cuda" else "cpu"
    # Task: checked against the schema (types, shapes, ranges); the variant sets the switches.
    task = c["task"]
    task = config.apply_overrides(config.load_task_config(task["name"]), {k: v for k, v in task.items() if k != "name"})
    task.update(switches(c["variant"]))
    c["task"] = task
    # The evaluation's scenario definition is fixed now, so a later edit of tasks/ cannot change it.
    c["eval"]["task_config"] = rundir.eval_task_config(c)
    config.algo_hyperparameters(c["algo"]["name"], {k: v for k, v in c["algo"].items() if k != "name"})
    if c["run_dir"] is None:
        reading = "" if c["reading"] == "paper" else f"-{c['reading']}"
        name = f"{task['name']}{reading}-{c['algo']['name']}-{c['variant']}-s{c['seed']}"
        if overrides_name:  # a short hash: the overrides themselves may hold characters no path should
            name += "-" + hashlib.sha256(overrides_name.encode()).hexdigest()[:8]
        c["run_dir"] = str(Path(c["out_dir"]) / name)
    if c["compile"] == "auto":  # compiled step math only where it pays back; a run goes on as it began
        began = _recorded(Path(c["run_dir"]), "compile")
        c["compile"] = began if isinstance(began, bool) else c["episodes"] >= config.COMPILE_FROM_EPISODES
    return c


def resolve_configs(cfg: DictConfig, overrides_name: str = "") -> list[dict]:
    """The run configs of a command: :func:`resolve_config`'s one, or with ``seeds=[k, ...]`` one per
    seed, each the very config (and run directory) that ``seed=k`` in its place resolves to."""
    seeds = cfg.get("seeds")
    if seeds is None:
        return [resolve_config(cfg, overrides_name)]
    seeds = list(seeds) if OmegaConf.is_list(seeds) else seeds
    if (not isinstance(seeds, list) or not seeds or len(set(seeds)) != len(seeds)
            or not all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in seeds)):
        raise ConfigError(f"seeds={seeds} must be a list of distinct seeds >= 0, e.g. seeds=[0,1,2]")
    if cfg.get("run_dir") is not None:
        raise ConfigError("run_dir names one run; seeds=[...] trains several: give out_dir instead")
    out = []
    for k in seeds:
        one = cfg.copy()
        one.seeds, one.seed = None, k
        out.append(resolve_config(one, overrides_name))
    return out


def _recorded(run_dir: Path, key: str):
    """The value of ``key`` in the config of the run in ``run_dir``; None where there is none (or it
    cannot be read: opening the run then says why)."""
    if not (run_dir / "config.yaml").is_file():
        return None
    try:
        return rundir.read_config(run_dir).get(key)
    except ConfigError:
        return None


def open_run(c: dict) -> dict | None:
    """The checkpoint to continue from (None: a fresh run). Refuses an existing run unless
    resume=true or auto (auto also starts a run not yet begun), and a run whose config or
    files do not fit; changes nothing on disk."""
    run_dir = Path(c["run_dir"])
    if c["resume"] == "auto" and not (run_dir / "config.yaml").is_file():
        # auto: a run not yet started starts; an empty directory is not a run
        if rundir.holds_files(run_dir):
            raise rundir.RunDirError(f"resume=auto but {run_dir} holds files and no run (no config.yaml); "
                                     "move them away or pick another run_dir")
        return None
    if not c["resume"]:
        if rundir.holds_files(run_dir):  # (its writer's lock alone: a run that never began)
            raise ConfigError(f"{run_dir} already exists; pass resume=true to continue it, or pick another seed/out_dir/run_dir")
        return None
    if not (run_dir / "config.yaml").is_file():
        raise rundir.RunDirError(f"resume=true but {run_dir} holds no run (no config.yaml)")
    rundir.check_files(run_dir)
    _check_same_config(run_dir, c)
    ckpt = run_dir / "checkpoints" / "latest.pt"
    return rundir.load_checkpoint(ckpt, rundir.run_identities(run_dir, c)) if ckpt.exists() else None


def finished(c: dict) -> bool:
    """Whether the run of ``c`` has finished its training (and its evaluation, when
    ``eval.at_end``) with this very config; a run of another config is an error."""
    run_dir = Path(c["run_dir"])
    if not (run_dir / "config.yaml").is_file() or not (run_dir / "checkpoints" / "final_agent.pt").is_file():
        return False
    _check_same_config(run_dir, c)
    return rundir.evaluated(run_dir) or not evaluates_at_end(c)


def evaluates_at_end(c: dict) -> bool:
    """Whether a run of ``c`` is evaluated right after its training."""
    return bool(c["eval"]["at_end"] and c["eval"]["trials"] > 0)


def _check_same_config(run_dir: Path, c: dict) -> None:
    """RunDirError unless the run in ``run_dir`` was started with config ``c``."""
    diff = rundir.config_diff(rundir.read_config(run_dir), c)
    if diff:
        raise rundir.RunDirError(f"{run_dir} was run with another config: " + "; ".join(diff[:4]))


def train(c: dict) -> dict:
    """Run (or continue) the training of config ``c``; returns its figures: ``run_dir``,
    ``episodes``, ``env_steps``, ``updates``, ``seconds`` (this process), ``env_steps_per_s``
    (time outside updates), ``updates_per_s`` (time in updates). Holds the run directory as its
    writer; an interruption is a :class:`dynarm.cli.Interrupted`, a refused write a
    :class:`dynarm.cli.Failure`, each saying where the run stopped."""
    return train_group([c])[0]


def train_group(cs: list[dict]) -> list[dict]:
    """Train the runs of configs ``cs`` (of one shape: they differ in their seed and run
    directory) side by side in this process, one env each and their updates as one
    (:class:`dynarm.algos.base.AgentGroup`); each run's directory, records and checkpoints are
    those it writes alone. Returns :func:`train`'s figures for each."""
    run_dirs = [Path(c["run_dir"]) for c in cs]
    with contextlib.ExitStack() as held:
        for run_dir in run_dirs:
            held.enter_context(rundir.writer(run_dir))
        states = [open_run(c) for c in cs]
        progress = [{"episodes": (s or {}).get("episodes_done", 0), "checkpoint": None if s is None else s["episodes_done"]}
                    for s in states]
        try:
            return _train(cs, states, progress)
        except KeyboardInterrupt as e:
            where = [(f"interrupted at episode {p['episodes']}", _go_on(d, p)) for d, p in zip(run_dirs, progress)]
            if len(cs) == 1:
                raise cli.Interrupted(*where[0], cli.interrupt_status(e)) from None
            raise cli.Interrupted("interrupted", "; ".join(f"{d.name}: {w}, {then}" for d, (w, then) in zip(run_dirs, where)),
                                  cli.interrupt_status(e)) from None
        except OSError as e:
            if not cli.write_failed(e):
                raise
            where = "; ".join((f"{d.name}: " if len(cs) > 1 else "") + f"at episode {p['episodes']}; {_go_on(d, p)}"
                              for d, p in zip(run_dirs, progress))
            raise cli.Failure(f"{cli.describe(e)}, {where} once it can be written") from None


def _go_on(run_dir: Path, progress: dict) -> str:
    """What an interrupted run keeps and how to go on with it."""
    if progress["checkpoint"] is not None:
        return f"the last checkpoint is episode {progress['checkpoint']}; continue with resume=true"
    if (run_dir / "config.yaml").is_file():
        return "no checkpoint yet; start it again with resume=true"
    return "nothing was written; start it again with the same command"


@dataclasses.dataclass
class _Run:
    """One run of a group being trained: its config, env, agent, buffer, generator of warm-up
    actions and buffer samples, recorder and :func:`train_group`'s ``progress`` entry; the
    counters a checkpoint holds (:data:`CHECKPOINT_COUNTS`); and the training loop's own state,
    which :func:`_loop` sets up."""

    c: dict
    env: object
    agent: object
    buffer: object
    gen: torch.Generator
    progress: dict
    recorder: object = None
    # what a checkpoint holds, beside the weights and generators
    episodes_done: int = 0
    global_step: int = 0  # env steps, over all of the run's envs
    updates: int = 0
    update_credit: float = 0.0  # updates owed: updates_per_step per env step, paid whole
    wall_offset: float = 0.0  # training seconds before this process (the checkpoint's wall_time)
    file_index: int = 0  # the train MCAP file being written
    # the loop's state (:func:`_loop`)
    episodes: object = None  # dynarm.rollout.Episodes: the env's episodes and their records
    obs: torch.Tensor | None = None
    next_obs: torch.Tensor | None = None
    info: dict | None = None
    done: tuple | None = None  # (terminated, truncated) of the last step
    recent: list = dataclasses.field(default_factory=list)  # the last 100 episodes' summaries
    period_updates: int = 0  # updates since the last /train/metrics record
    next_checkpoint: int = 0  # the episode count of the next checkpoint
    t_updates: float = 0.0  # seconds in the group updates this run took part in
    steps_at_start: int = 0  # global_step and updates when this process took the run up
    updates_at_start: int = 0
    bar: object = None  # its tqdm bar

    @property
    def device(self) -> torch.device:
        return torch.device(self.c["device"])

    @property
    def task(self) -> dict:
        return self.c["task"]

    @property
    def train_cfg(self) -> dict:
        return self.c["train"]

    @property
    def n(self) -> int:
        return self.env.num_envs


# A checkpoint's counters: the keys save_checkpoint writes and a resume reads back (wall_time is
# the run's training seconds so far, kept as wall_offset).
CHECKPOINT_COUNTS = ("episodes_done", "global_step", "updates", "update_credit", "wall_time", "file_index")


def _train(cs: list[dict], states: list[dict | None], progress: list[dict]) -> list[dict]:
    """:func:`train_group`'s work, each run from its checkpoint ``states[i]`` (None: a fresh
    run); keeps ``progress`` (``episodes`` done, the last ``checkpoint``'s episode) up to date."""
    from dynarm.algos import ReplayBuffer, make_algo
    from dynarm.algos.base import AgentGroup
    from dynarm.recording import NullRecorder, RunRecorder
    from dynarm.task import make_env

    torch.set_num_threads(cs[0]["torch_threads"])
    runs: list[_Run] = []
    try:
        for c, state, prog in zip(cs, states, progress):
            run_dir, mcap_dir = Path(c["run_dir"]), Path(c["run_dir"]) / "mcap"
            device, task, train_cfg = torch.device(c["device"]), c["task"], c["train"]
            env = make_env(task["name"], num_envs=c["num_envs"], sim_backend=c["sim_backend"], task_config=task,
                           compile=c["compile"])
            agent = make_algo(c["algo"]["name"], env.obs_dim, 6, {k: v for k, v in c["algo"].items() if k != "name"},
                              device=device, seed=c["seed"])
            buffer = ReplayBuffer(train_cfg["buffer_size"], env.obs_dim, 6, device=device)
            gen = torch.Generator().manual_seed(c["seed"] + 12345)  # random warm-up actions, buffer sampling
            env.reset(seed=c["seed"])
            run = _Run(c, env, agent, buffer, gen, prog)
            runs.append(run)
            # Only now, with everything built and loaded, does anything on disk change.
            if state is None:
                rundir.set_aside(sorted(mcap_dir.glob("train-*.mcap")), "restarted")  # resume=true before any checkpoint
                (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
                rundir.write_config(run_dir, c)
                rundir.write_commit(run_dir)  # what dynarm.tools.export records as the run's commit
            else:
                with rundir.reading(run_dir / "checkpoints" / "latest.pt"):
                    agent.load_state_dict(state["agent"])
                    buffer.load_state_dict(state["buffer"])
                    gen.set_state(state["gen"])
                    env.set_rng_state(state["env_rng"])
                    for k in CHECKPOINT_COUNTS:
                        setattr(run, "wall_offset" if k == "wall_time" else k, state[k])
                # Files written after the checkpoint hold episodes that will be run again: keep them aside.
                rundir.set_aside([p for p in sorted(mcap_dir.glob("train-*.mcap"))
                                  if int(p.stem.split("-")[1]) >= run.file_index], "after-checkpoint")
                if note := rundir.record_resume(run_dir, run.episodes_done):  # the code may have changed since
                    print(note, file=sys.stderr)
            run.recorder = (RunRecorder(mcap_dir, "train", c, start_index=run.file_index) if c["record"]
                            else NullRecorder(run.file_index))
        group = AgentGroup([r.agent for r in runs])  # after loading: it shares the agents' optimizer state
        return _loop(runs, group)
    finally:
        for r in runs:
            try:
                if r.recorder is not None:
                    r.recorder.close()  # an interrupted run's file reads to its end
            except OSError:
                pass  # a refused write: the file stays as it is (a crashed file), the error is the one reported
            r.env.close()


def _loop(runs: list[_Run], group) -> list[dict]:
    """The training loop of :func:`_train`: each run from its checkpoint counters, all stepped together, one
    env step each, and updated together; a run that has trained its episodes leaves the loop
    (its final agent saved) while the others go on. Returns :func:`train`'s figures, per run."""
    from tqdm import tqdm

    from dynarm.rollout import Episodes
    from dynarm.task.rewards import guidance_rate

    t0 = time.perf_counter()
    for i, r in enumerate(runs):
        c = r.c
        r.episodes = Episodes(r.env, r.recorder, first_episode=r.episodes_done,
                              clock=lambda r=r: r.wall_offset + time.perf_counter() - t0)
        r.env.set_rate(_rate_now(r, guidance_rate))
        r.obs = r.episodes.start()
        r.next_checkpoint = (r.episodes_done // r.train_cfg["checkpoint_every"] + 1) * r.train_cfg["checkpoint_every"]
        r.steps_at_start, r.updates_at_start = r.global_step, r.updates
        r.bar = tqdm(total=c["episodes"], initial=r.episodes_done, unit="ep", disable=not c["progress"],
                     dynamic_ncols=True, position=i if len(runs) > 1 else None,
                     desc=f"{r.task['name']} {c['algo']['name']} {c['variant']} s{c['seed']}")
    stats: dict[int, dict] = {}
    active = [i for i, r in enumerate(runs) if r.episodes_done < r.c["episodes"]]
    for i in set(range(len(runs))) - set(active):  # (a run with all its episodes trained: nothing to do)
        stats[i] = _end(runs[i], t0)
    while active:
        # act: uniform random during warm-up, then the policy (its own seeded noise); step and store
        for i in active:
            r = runs[i]
            if r.global_step < r.train_cfg["learning_starts"]:
                action = (2 * torch.rand(r.n, 6, generator=r.gen) - 1).to(r.device)
            else:
                action = r.agent.act(r.obs.to(r.device))
            r.next_obs, reward, terminated, truncated, r.info = r.env.step(action)
            r.global_step += r.n
            # next_obs is the real last observation even when the episode ends: the reset below
            # writes into a copy of it, and the buffer copies what it stores.
            r.buffer.add(r.obs.to(r.device), action, reward.to(r.device), r.next_obs.to(r.device), terminated.to(r.device))
            r.done = (terminated, truncated)
            if r.global_step >= r.train_cfg["learning_starts"] and len(r.buffer) >= r.agent.cfg.batch_size:
                r.update_credit += r.train_cfg["updates_per_step"] * r.n
        # update: each run as many times as its credit allows, the runs due updated together
        while due := [i for i in active if runs[i].update_credit >= 1.0]:
            tu = time.perf_counter()
            group.update({i: runs[i].buffer.sample(runs[i].agent.cfg.batch_size, runs[i].gen) for i in due})
            tu = time.perf_counter() - tu
            for i in due:
                r = runs[i]
                r.updates += 1
                r.period_updates += 1
                r.update_credit -= 1.0
                r.t_updates += tu
        for i in list(active):
            if _record(runs[i], t0, guidance_rate):
                active.remove(i)
                stats[i] = _end(runs[i], t0)
    return [stats[i] for i in range(len(runs))]


def _rate_now(r: _Run, guidance_rate) -> float:
    """The guidance rate of run ``r`` now, from its count of completed training episodes."""
    return guidance_rate(r.episodes_done, r.c["episodes"]) if r.task["guidance"] else 1.0


def _record(r: _Run, t0: float, guidance_rate) -> bool:
    """Run ``r``'s step after its update: record it; write, summarise and count finished episodes;
    checkpoint; reset the finished envs. Whether the run has trained all its episodes."""
    c, train_cfg, progress = r.c, r.train_cfg, r.progress
    finished = r.episodes.record(r.info, *r.done)
    if not finished:
        r.obs = r.next_obs
        return False
    for i in finished:
        r.recent = (r.recent + [r.episodes.finish(i)])[-100:]
        r.episodes_done += 1
        progress["episodes"] = r.episodes_done
        r.bar.update(1)
        if r.episodes_done % train_cfg["metrics_every"] == 0:
            el = time.perf_counter() - t0
            means = r.agent.metrics()  # over the period's updates; NaN for a term none computed
            r.recorder.write_metrics(dict(
                episode=r.episodes_done, env_steps=r.global_step, updates=r.updates,
                # None before the first update and for terms an algorithm lacks
                **{k: (None if r.period_updates == 0 or math.isnan(means[k]) else means[k]) for k in ALGO_METRICS},
                updates_per_s=(r.updates - r.updates_at_start) / max(r.t_updates, 1e-9),
                env_steps_per_s=(r.global_step - r.steps_at_start) / max(el - r.t_updates, 1e-9),
                wall_time=r.wall_offset + el,
            ))
            r.period_updates = 0
    if c["progress"]:
        r.bar.set_postfix_str(
            f"steps/s {(r.global_step - r.steps_at_start) / (time.perf_counter() - t0):.0f}  "
            f"succ {sum(e['success'] for e in r.recent) / len(r.recent):.0%}  "
            f"ret {sum(e['return'] for e in r.recent) / len(r.recent):.1f}  rate {_rate_now(r, guidance_rate):.2f}"
        )
    # checkpoint: a new MCAP file starts with it, so a crash loses at most one period
    if r.episodes_done >= r.next_checkpoint or r.episodes_done >= c["episodes"]:
        every = train_cfg["checkpoint_every"]
        r.next_checkpoint = (r.episodes_done // every + 1) * every
        with cli.signals_deferred():  # the new file and the checkpoint naming it, both or neither
            r.file_index = r.recorder.rotate()
            rundir.save_checkpoint(
                Path(c["run_dir"]) / "checkpoints" / "latest.pt", rundir.config_identity(c), agent=r.agent.state_dict(),
                buffer=r.buffer.state_dict(), gen=r.gen.get_state(), env_rng=r.env.rng_state(),
                episodes_done=r.episodes_done, global_step=r.global_step, updates=r.updates,
                update_credit=r.update_credit, wall_time=r.wall_offset + time.perf_counter() - t0, file_index=r.file_index)
            progress["checkpoint"] = r.episodes_done
    if r.episodes_done >= c["episodes"]:
        return True
    # reset the finished envs into fresh episodes, at the rate of the episode count now
    r.env.set_rate(_rate_now(r, guidance_rate))
    r.obs = r.episodes.restart(r.next_obs, finished)
    return False


def _end(r: _Run, t0: float) -> dict:
    """Close run ``r``'s bar and recorder, say what it trained, save its final agent; its figures."""
    r.bar.close()
    r.recorder.close()
    el = time.perf_counter() - t0
    stats = dict(run_dir=Path(r.c["run_dir"]), episodes=r.episodes_done, env_steps=r.global_step, updates=r.updates,
                 seconds=el, env_steps_per_s=(r.global_step - r.steps_at_start) / max(el - r.t_updates, 1e-9),
                 updates_per_s=(r.updates - r.updates_at_start) / max(r.t_updates, 1e-9))
    n_recent = max(len(r.recent), 1)
    # a resumed run's seconds: its training time in all (what its records' wall_time says), and this process's
    took = f"{el:.0f} s" if not r.wall_offset else f"{r.wall_offset + el:.0f} s in all ({el:.0f} s in this process)"
    print(f"trained {r.episodes_done} episodes ({r.global_step} env steps, {r.updates} updates) in {took}: "
          f"env {stats['env_steps_per_s']:.0f} steps/s, {stats['updates_per_s']:.0f} updates/s; last {len(r.recent)} "
          f"episodes {sum(e['success'] for e in r.recent) / n_recent:.0%} success -> {r.c['run_dir']}")
    rundir.save_agent(Path(r.c["run_dir"]), r.agent)
    return stats


class JobFailed(Exception):
    """A job of a sweep failed (its error is printed); the sweep runs the others."""


class _Escape(BaseException):
    """Carries a single run's error past Hydra's job runner (which catches Exception, prints the
    job's overrides and re-raises it) to :func:`main`, which prints it as one line."""

    def __init__(self, error: Exception):
        super().__init__(error)
        self.error = error


@hydra.main(version_base=None, config_path="conf", config_name="train")
def train_job(cfg: DictConfig) -> None:
    """One job, composed by Hydra: resolve the config, train, evaluate."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hc = HydraConfig.get()
    try:
        if cfg.get("seeds") is not None and any(o.split("=")[0].lstrip("+~") == "seed" for o in hc.overrides.task):
            raise ConfigError("give seed=k or seeds=[k, ...], not both")
        cs = resolve_configs(cfg, hc.job.override_dirname)
        with contextlib.ExitStack() as held:  # one writer of each run from the first check to the evaluation's end
            for c in cs:
                held.enter_context(rundir.writer(c["run_dir"]))
            todo = []
            for c in cs:
                if c["resume"] == "auto" and finished(c):
                    print(f"{c['run_dir']}: trained and evaluated already; nothing to do (resume=auto)")
                else:
                    todo.append(c)
            if not todo:
                return
            stats = train_group(todo)
            results = [_evaluate_at_end(c, st["run_dir"]) if evaluates_at_end(c) else None for c, st in zip(todo, stats)]
        if hc.mode != RunMode.MULTIRUN:  # a sweep's jobs end without it: their lines would interleave
            from dynarm import next_steps

            for c, st, res in zip(todo, stats, results):
                next_steps.report(c, st, res)
    except Exception as e:
        if hc.mode != RunMode.MULTIRUN:
            raise _Escape(e) from None
        if isinstance(e, ConfigError):  # (RunDirError is one) Hydra records the job as failed, runs the others
            cli.print_error(e)
            raise JobFailed("the sweep had failed jobs (each one's error is above); the others ran") from None
        raise


def _evaluate_at_end(c: dict, run_dir: Path) -> dict:
    """The evaluation that follows training (its results); interrupted, it says how the run goes on."""
    from dynarm.evaluate import evaluate_run

    # An evaluation cut short (its files, no results.json) is set aside and run again by
    # resume=auto, and by resume=true (which an interrupted one says to continue with).
    cut_short = c["resume"] is True and not rundir.evaluated(run_dir)
    try:
        return evaluate_run(run_dir, progress=c["progress"], force=c["resume"] == "auto" or cut_short)
    except cli.Interrupted as e:
        raise cli.Interrupted(e.where, f"training is done (the last checkpoint is episode {c['episodes']}); "
                              "continue with resume=true", e.status) from None


def hydra_error(e: Exception) -> str:
    """One line for an error of Hydra's composition: an unknown task, algorithm or reading (with the
    choices), an unknown key, an override it cannot parse."""
    from hydra.errors import MissingConfigException

    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    if isinstance(e, MissingConfigException) and e.options:
        group = (e.missing_cfg_file or "").rpartition("/")[0]
        return f"{lines[0]}; the choices of {group or 'it'}: {', '.join(e.options)}"
    text = ". ".join(ln.rstrip(".") for ln in lines)
    if e.__cause__ is not None:  # OmegaConf's reason (e.g. "Key 'foo' is not in struct")
        text += f" ({str(e.__cause__).strip().splitlines()[0]})"
    return text


def main(argv: list[str] | None = None) -> int:
    """``dynarm-train`` / ``python -m dynarm.train [key=value ...]``: Hydra's command line
    (``-m`` sweeps, ``--cfg job``, ...). Every error is one ``error:`` line (:mod:`dynarm.cli`):
    a bad config or override, Hydra's composition errors (``task=DynArmEnv3``) and a broken run
    directory exit with status 2; ``--debug`` (taken out before Hydra reads the arguments) or
    ``DYNARM_DEBUG=1`` shows the traceback."""
    args = sys.argv[1:] if argv is None else list(argv)
    return cli.run(lambda: _run_hydra([a for a in args if a != cli.DEBUG_FLAG]), args, bad_input=(JobFailed,))


def _run_hydra(args: list[str]) -> None:
    from hydra.errors import HydraException

    saved_argv, saved_full = sys.argv, os.environ.get("HYDRA_FULL_ERROR")
    sys.argv = [sys.argv[0], *args]  # hydra.main reads the command line from sys.argv
    # Hydra raises its errors instead of printing them over several lines with exit status 1.
    os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        train_job()
    except _Escape as e:
        raise e.error from None
    except HydraException as e:
        raise ConfigError(hydra_error(e)) from e
    finally:
        sys.argv = saved_argv
        if saved_full is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = saved_full


if __name__ == "__main__":
    sys.exit(main())
