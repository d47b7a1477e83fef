"""Uniform replay buffer for off-policy agents (SAC, DDPG).

Transitions live in one preallocated (capacity, fields) tensor on ``device`` (a ring: when
full, the oldest entries are overwritten); ``obs``, ``action``, ``reward``, ``next_obs`` and
``terminated`` are column views of it, so a sample is one row gather, not one per field.
``add`` takes batches, one row per parallel environment.

Only ``terminated`` is stored as the "done" flag: a time-limit truncation is not a
terminal state, so the critic must still bootstrap from ``next_obs`` there. The trainer
passes the real last observation of a truncated episode as ``next_obs`` (not the reset
observation of the next one).

``state_dict`` holds tensors and ints only (loadable with ``torch.load(weights_only=True)``),
copied to the CPU and cut to the filled part so that a checkpoint taken early is small.
"""

from __future__ import annotations

import torch


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, act_dim: int, device: torch.device | str = "cpu"):
        if capacity <= 0:
            raise ValueError(f"ReplayBuffer capacity must be positive, got {capacity}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.device = torch.device(device)
        self._widths = (self.obs_dim, self.act_dim, 1, self.obs_dim, 1)  # in _FIELDS order
        self.data = torch.zeros(self.capacity, sum(self._widths), dtype=torch.float32, device=self.device)
        self.ptr = 0  # next slot to write
        self.size = 0  # number of valid rows

    _FIELDS = ("obs", "action", "reward", "next_obs", "terminated")  # terminated as float: used as (1 - terminated)

    def _join(self, cols: dict, n: int) -> torch.Tensor:
        """(n, fields) rows on the device from the per-field tensors, in _FIELDS order."""
        return torch.cat([cols[k].reshape(n, -1).to(device=self.device, dtype=torch.float32) for k in self._FIELDS], 1)

    def _split(self, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        cols = dict(zip(self._FIELDS, rows.split(self._widths, dim=-1)))
        cols["reward"], cols["terminated"] = cols["reward"].squeeze(-1), cols["terminated"].squeeze(-1)
        return cols

    obs = property(lambda self: self._split(self.data)["obs"])
    action = property(lambda self: self._split(self.data)["action"])
    reward = property(lambda self: self._split(self.data)["reward"])
    next_obs = property(lambda self: self._split(self.data)["next_obs"])
    terminated = property(lambda self: self._split(self.data)["terminated"])

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward, next_obs, terminated) -> None:
        """Append a batch of B transitions: (B,obs_dim), (B,act_dim), (B,), (B,obs_dim), (B,)."""
        cols = {
            "obs": torch.as_tensor(obs).reshape(-1, self.obs_dim),
            "action": torch.as_tensor(action).reshape(-1, self.act_dim),
            "reward": torch.as_tensor(reward).reshape(-1),
            "next_obs": torch.as_tensor(next_obs).reshape(-1, self.obs_dim),
            "terminated": torch.as_tensor(terminated).reshape(-1),
        }
        n = cols["obs"].shape[0]
        if any(c.shape[0] != n for c in cols.values()):
            raise ValueError(f"ReplayBuffer.add: batch sizes differ: { {k: c.shape[0] for k, c in cols.items()} }")
        if n == 0:
            return
        if n > self.capacity:  # only the newest `capacity` rows could survive anyway
            cols = {k: c[-self.capacity :] for k, c in cols.items()}
            self.ptr = (self.ptr + n - self.capacity) % self.capacity
            n = self.capacity
        idx = (self.ptr + torch.arange(n, device=self.device)) % self.capacity
        self.data[idx] = self._join(cols, n)
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """Uniform sample with replacement; indices drawn from `generator` (reproducible)."""
        if self.size == 0:
            raise RuntimeError("ReplayBuffer.sample called on an empty buffer")
        idx = torch.randint(0, self.size, (batch_size,), generator=generator, device=generator.device)
        return self._split(self.data.index_select(0, idx.to(self.device)))

    def state_dict(self) -> dict:
        # Rows [0, size) are exactly the valid ones (the ring fills from 0), so storing them
        # plus `ptr` restores the buffer exactly, full or not.
        sd = {k: v.cpu().clone() for k, v in self._split(self.data[: self.size]).items()}
        sd.update(capacity=self.capacity, obs_dim=self.obs_dim, act_dim=self.act_dim, ptr=self.ptr, size=self.size)
        return sd

    def load_state_dict(self, sd: dict) -> None:
        for key in ("capacity", "obs_dim", "act_dim"):
            if int(sd[key]) != getattr(self, key):
                raise ValueError(f"ReplayBuffer.load_state_dict: {key} is {sd[key]} in the checkpoint, {getattr(self, key)} here")
        size, ptr = int(sd["size"]), int(sd["ptr"])
        self.data.zero_()
        if size:
            self.data[:size] = self._join(sd, size)
        self.size, self.ptr = size, ptr
