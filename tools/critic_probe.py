"""Probe a run's critic at its latest checkpoint: Q at the actions its replay buffer holds, at
the actor's own action mu(s), and at uniform random actions, beside the mean reward of the
same steps. An overestimating critic shows as Q far above anything those rewards add up to
(at most about r / (1 - gamma)), and an actor that sits on the critic's peaks as Q(s, mu(s))
above Q at the stored actions.

    python -m dynarm.tools.critic_probe datasets/<run>... [--steps 5000] [--draws 8]

Two slices of the buffer: its first ``--steps`` transitions (the warm-up's random actions)
and its last ``--steps`` (the newest). Q is the first critic (SAC's and twin-critic DDPG's
Q1); mu(s) is the deterministic action, tanh of the actor's mean. Datasets only: the
checkpoint, with its buffer, is in ``datasets/<run>/checkpoints/latest.pt``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import polars as pl
import torch

from dynarm import cli, rundir
from dynarm.algos import make_algo


def probe(run: Path, steps: int, draws: int, seed: int = 0) -> list[dict]:
    """One row per buffer slice of ``run``'s latest checkpoint (a RunDirError if it has none)."""
    path = run / "checkpoints" / "latest.pt"
    # the checkpoint carries the identity of the config as the trainer wrote it; the agent is
    # built from the filled one (a run older than a key had that key's old value, not today's default)
    state = rundir.load_checkpoint(path, rundir.config_identity(rundir.read_config(run, filled=False)))
    algo = rundir.read_config(run)["algo"]
    a, b = state["agent"], state["buffer"]
    with rundir.reading(path):
        agent = make_algo(algo["name"], int(a["obs_dim"]), int(a["act_dim"]),
                          {k: v for k, v in algo.items() if k != "name"}, "cpu", 0)
        agent.load_state_dict(a)
        size = int(b["size"])
        obs, action, reward = (b[k][:size].float() for k in ("obs", "action", "reward"))
    gamma = float(agent.cfg.gamma)

    def q1(s, act):
        return agent.q(torch.cat([s, act], -1))[0, :, 0]

    g = torch.Generator().manual_seed(seed)
    rows = []
    for name, sl in (("first", slice(0, min(steps, size))), ("last", slice(max(size - steps, 0), size))):
        s, act, r = obs[sl], action[sl], reward[sl]
        if not len(s):
            continue
        with torch.no_grad():
            mu = agent.policy(s, deterministic=True)
            q_buf, q_mu = q1(s, act), q1(s, mu)
            q_uni = torch.stack([q1(s, torch.rand(act.shape, generator=g) * 2 - 1) for _ in range(draws)])
        rows.append({"run": run.name, "episodes": int(state["episodes_done"]), "slice": f"{name} {len(s)}",
                     "mean r": r.mean().item(), "r / (1 - gamma)": r.mean().item() / (1 - gamma),
                     "Q(s, a stored)": q_buf.mean().item(), "Q(s, mu(s))": q_mu.mean().item(),
                     "Q(s, uniform a)": q_uni.mean().item(), "Q spread over a": q_uni.std(0).mean().item(),
                     "|a stored|": act.norm(dim=-1).mean().item(), "|mu(s)|": mu.norm(dim=-1).mean().item()})
    return rows


@cli.entry_point()
def main(argv: list[str] | None = None) -> int:
    ap = cli.OneLineParser(prog="python -m dynarm.tools.critic_probe", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--steps", type=int, default=5000, help="transitions per slice (default 5000)")
    ap.add_argument("--draws", type=int, default=8, help="uniform actions drawn per state (default 8)")
    a = ap.parse_args(argv)
    if a.steps < 1 or a.draws < 2:
        raise cli.BadInput("--steps must be >= 1 and --draws >= 2")
    rows, failed = [], False
    for run in a.runs:
        try:
            rows += probe(run, a.steps, a.draws)
        except rundir.RunDirError as e:
            cli.print_error(e)
            failed = True
    if rows:
        with pl.Config(tbl_rows=-1, tbl_cols=-1, float_precision=2, tbl_hide_dataframe_shape=True,
                       tbl_hide_column_data_types=True, tbl_formatting="MARKDOWN", fmt_str_lengths=80,
                       tbl_width_chars=250):
            print(pl.DataFrame(rows))
    return 2 if failed or not rows else 0


if __name__ == "__main__":
    sys.exit(main())
