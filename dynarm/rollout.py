"""The episode loop shared by training and evaluation: the N envs of one batched env each
run an episode; every step's records go to that env's episode, a finished episode is
summarised and written to the recorder, and its env is reset — with a fresh random
episode in training, with the next scenario of the queue in evaluation (an env whose
queue is empty stops)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

import torch

from dynarm.records import episode_summary, step_records


class Episodes:
    """The episodes in flight in ``env``; the caller steps the env and hands each step here.

    ``scenarios=None``: training, episode ids ``first_episode, first_episode + 1, ...`` in
    the order episodes start. Otherwise: evaluation, one episode per scenario id, in order,
    the episode id being the scenario id.
    """

    def __init__(self, env, recorder, *, first_episode: int = 0, scenarios: Iterable[int] | None = None,
                 clock: Callable[[], float] = time.perf_counter):
        n = env.num_envs
        self.env, self.recorder, self.clock = env, recorder, clock
        self.queue = None if scenarios is None else list(scenarios)
        if self.queue is None:
            self.ids = list(range(first_episode, first_episode + n))
            self.next_id = first_episode + n
        else:
            self.ids, self.queue = self.queue[:n], self.queue[n:]
        self.running = [i < len(self.ids) for i in range(n)]
        self.ids += [-1] * (n - len(self.ids))
        self.steps: list[list[dict]] = [[] for _ in range(n)]

    def start(self) -> torch.Tensor:
        """Reset every env into its first episode; returns the observations."""
        if self.queue is None:
            options = {"env_idx": torch.arange(self.env.num_envs, device=self.env.device)}
        else:
            options = {"scenario": torch.tensor([k if k >= 0 else 0 for k in self.ids])}
        obs, _ = self.env.reset(options=options)
        return obs

    @property
    def any_running(self) -> bool:
        return any(self.running)

    def record(self, info: dict, terminated: torch.Tensor, truncated: torch.Tensor) -> list[int]:
        """Add one step of every running env; returns the envs whose episode ended at it."""
        step_idx = [len(s) for s in self.steps]
        for i, rec in enumerate(step_records(info, terminated, truncated, self.ids, step_idx, self.env.dt)):
            if self.running[i]:
                self.steps[i].append(rec)
        done = (terminated | truncated).cpu().tolist()
        return [i for i in range(len(done)) if self.running[i] and done[i]]

    def finish(self, i: int) -> dict:
        """Write env ``i``'s finished episode (steps, then summary); returns the summary."""
        summary = episode_summary(self.steps[i], self.clock())
        self.recorder.write_episode(self.steps[i], summary)
        self.steps[i] = []
        return summary

    def restart(self, obs: torch.Tensor, finished: list[int]) -> torch.Tensor:
        """Reset the ``finished`` envs into their next episodes; returns ``obs`` with their
        rows replaced by the reset observations (a copy: the caller's tensor is left alone)."""
        if self.queue is None:
            for i in finished:
                self.ids[i], self.next_id = self.next_id, self.next_id + 1
            again = finished
        else:
            for i in finished:
                if self.queue:
                    self.ids[i] = self.queue.pop(0)
                else:
                    self.running[i] = False
            again = [i for i in finished if self.running[i]]
        if not again:
            return obs
        idx = torch.tensor(again, dtype=torch.long)
        options = {"env_idx": idx.to(self.env.device)}
        if self.queue is not None:
            options["scenario"] = torch.tensor([self.ids[i] for i in again])
        reset_obs, _ = self.env.reset(options=options)
        obs = obs.clone()
        obs[idx.to(obs.device)] = reset_obs[idx.to(obs.device)]
        return obs
