"""``dynarm-watch RUN|policy.pt [--set NAME] [--trials K] (--spawn | --serve | --save FILE)`` — a
trained policy rolled out on evaluation scenarios, each step streamed to Rerun as it happens.

The scene and its entities are the replay's (:class:`dynarm.tools.rerun_scene.Scene`,
docs/rerun.md); trials follow one another on the ``step`` and ``sim_time`` timelines. The
env is built as the evaluator builds it (:mod:`dynarm.evaluate`): the run's evaluation
task (``eval.task_config``), deterministic actions, guidance rate 1 (the policy alone).
Scenarios: the run's own evaluation scenarios by default, or a named set of the suite
(``--set``: paper, crossing, fast, scattered, wide; :mod:`dynarm.task.suite`); trial ``k``
is scenario ``k``.

``RUN`` is a run directory (``checkpoints/``, or an exported run: ``config.yaml`` +
``policy.pt``) or a ``policy.pt`` with the run's ``config.yaml`` beside it.
``--spawn`` opens a native viewer, ``--serve`` serves a web viewer (headless machines: forward
the port, open ``http://localhost:PORT``), ``--save`` writes an ``.rrd``. With a viewer the
steps are paced to simulated time (``--fast``: as fast as they come). Bad input (no such
run, unknown set) is one ``error:`` line and exit status 2.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import rerun as rr
import torch

from dynarm import cli, rundir
from dynarm.config import ConfigError
from .rerun_scene import Scene, blueprint

APP_ID = "dynarm_watch"


def load(source: Path, device: torch.device):
    """(agent, run config, name) of a run directory or a ``policy.pt`` beside its config."""
    from dynarm.task import obs_dim

    source = Path(source)
    if source.is_dir():
        c = rundir.load_config(source)
        return rundir.load_agent(source, c, obs_dim(c["task"]), device), c, source.name
    if source.is_file():
        if not (source.parent / "config.yaml").is_file():
            raise rundir.RunDirError(f"{source}: no config.yaml beside the policy (the run's task and scenarios)")
        from dynarm import load_policy

        c = rundir.load_config(source.parent)
        return load_policy(source, device), c, source.parent.name
    raise rundir.RunDirError(f"{source}: no such run directory or policy file")


def watch(source: Path, rec: rr.RecordingStream, *, set_name: str | None = None, trials: int = 5,
          pace: bool = False, progress: bool = True) -> list[dict]:
    """Roll the policy out on ``trials`` scenarios, logging every step to ``rec``; returns the
    episode summaries."""
    from dynarm.recording import NullRecorder
    from dynarm.rollout import Episodes
    from dynarm.task import make_env
    from dynarm.task.suite import get_set

    if trials <= 0:
        raise ConfigError(f"need --trials > 0, got {trials}")
    device = torch.device("cpu")
    agent, c, name = load(source, device)
    task = c["eval"]["task_config"]
    scenarios = get_set(set_name, task) if set_name else None  # an unknown name fails before the env is built
    env = make_env(task["name"], task_config=task)
    try:
        if scenarios is not None:
            env.use_scenarios(scenarios)
        env.set_rate(1.0)
        scene = Scene(rec, task)
        label = set_name or "own scenarios"
        episodes = Episodes(env, NullRecorder(), scenarios=range(trials))  # watching records nothing
        obs = episodes.start()
        summaries, started, t_wall = [], False, time.perf_counter()
        while episodes.any_running:
            with torch.no_grad():
                action = agent.act(obs.to(device), deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            finished = episodes.record(info, terminated, truncated)
            r = episodes.steps[0][-1]  # one env: the step just taken
            if not started:
                scene.begin(r["q"], f"{name}: trial {r['episode']} ({label}, scenario {r['scenario']})")
                started = True
            scene.step(r)
            if pace:  # no faster than simulated time, so the viewer shows the motion as it was
                ahead = scene.t0 + (r["sim_time"] or 0.0) - (time.perf_counter() - t_wall)
                if ahead > 0:
                    time.sleep(ahead)
            for i in finished:
                s = episodes.finish(i)
                scene.end(s)
                summaries.append(s)
                started = False
                if progress:
                    outcome = "success" if s["success"] else "collision" if s["collision"] else "timeout"
                    print(f"trial {s['episode']}: {outcome} after {s['length']} steps, return {s['return']:.3g}",
                          flush=True)
            obs = episodes.restart(obs, finished)
    finally:
        env.close()
    return summaries


@cli.entry_point(on_interrupt=lambda: cli.OK)  # Ctrl-C is how a served viewer is ended: not an error
def main(argv: list[str] | None = None) -> int:
    torch.set_num_threads(1)
    ap = cli.OneLineParser(prog="dynarm-watch", description=__doc__.split("\n\n")[0])
    ap.add_argument("source", type=Path, help="run directory, or a policy.pt with the run's config.yaml beside it")
    ap.add_argument("--set", dest="set_name", default=None,
                    help="scenario set of the suite (paper, crossing, fast, scattered, wide); default: the run's own")
    ap.add_argument("--trials", type=int, default=5, help="number of trials, scenarios 0..K-1 (default 5)")
    out = ap.add_mutually_exclusive_group(required=True)
    out.add_argument("--spawn", action="store_true", help="open a native Rerun viewer and stream to it")
    out.add_argument("--serve", action="store_true", help="serve a web viewer (headless machines)")
    out.add_argument("--save", type=Path, default=None, metavar="FILE", help="write an .rrd file")
    ap.add_argument("--port", type=int, default=9090, help="web viewer port for --serve (default 9090)")
    ap.add_argument("--fast", action="store_true", help="with a viewer: do not pace the steps to simulated time")
    ap.add_argument("-q", "--quiet", action="store_true", help="no per-trial lines")
    args = ap.parse_args(argv)
    src = args.source
    if not src.exists():
        raise cli.BadInput(f"{src}: no such run directory or policy file")
    rec = rr.RecordingStream(APP_ID)
    tmp = None
    try:
        if args.save:
            args.save.parent.mkdir(parents=True, exist_ok=True)
            tmp = args.save.with_name(f".{args.save.name}.tmp-{os.getpid()}")
            rec.save(tmp, default_blueprint=blueprint())
        elif args.spawn:
            rec.spawn(default_blueprint=blueprint())
        else:
            url = rec.serve_grpc(default_blueprint=blueprint())
            rr.serve_web_viewer(web_port=args.port, open_browser=False, connect_to=url)
            print(f"web viewer on http://localhost:{args.port} (Ctrl-C stops)", flush=True)
        summaries = watch(src, rec, set_name=args.set_name, trials=args.trials, pace=not (args.save or args.fast),
                          progress=not args.quiet)
        rec.flush()
        if args.save:
            rec.disconnect()  # closes the file: the footer is written
            os.replace(tmp, args.save)
            print(f"wrote {args.save} ({len(summaries)} trials, {sum(s['length'] for s in summaries)} steps); "
                  f"open it with: rerun {args.save}")
        elif args.serve:
            print("all trials shown; the viewer stays up until Ctrl-C", flush=True)
            while True:
                time.sleep(3600)
    finally:
        if tmp is not None and tmp.exists():
            tmp.unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main())
