"""Uniform replay buffer for off-policy agents (SAC, DDPG).

Transitions live in preallocated tensors on ``device`` (a ring: when full, the oldest
entries are overwritten). ``add`` takes batches, one row per parallel environment.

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
        f32 = dict(dtype=torch.float32, device=self.device)
        self.obs = torch.zeros(self.capacity, self.obs_dim, **f32)
        self.action = torch.zeros(self.capacity, self.act_dim, **f32)
        self.reward = torch.zeros(self.capacity, **f32)
        self.next_obs = torch.zeros(self.capacity, self.obs_dim, **f32)
        self.terminated = torch.zeros(self.capacity, **f32)  # float: used as (1 - terminated)
        self.ptr = 0  # next slot to write
        self.size = 0  # number of valid rows

    _FIELDS = ("obs", "action", "reward", "next_obs", "terminated")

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
        for k, c in cols.items():
            getattr(self, k)[idx] = c.to(device=self.device, dtype=torch.float32)
        self.ptr = (self.ptr + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """Uniform sample with replacement; indices drawn from `generator` (reproducible)."""
        if self.size == 0:
            raise RuntimeError("ReplayBuffer.sample called on an empty buffer")
        idx = torch.randint(0, self.size, (batch_size,), generator=generator, device=generator.device)
        idx = idx.to(self.device)
        return {k: getattr(self, k)[idx] for k in self._FIELDS}

    def state_dict(self) -> dict:
        # Rows [0, size) are exactly the valid ones (the ring fills from 0), so storing them
        # plus `ptr` restores the buffer exactly, full or not.
        sd = {k: getattr(self, k)[: self.size].cpu().clone() for k in self._FIELDS}
        sd.update(capacity=self.capacity, obs_dim=self.obs_dim, act_dim=self.act_dim, ptr=self.ptr, size=self.size)
        return sd

    def load_state_dict(self, sd: dict) -> None:
        for key in ("capacity", "obs_dim", "act_dim"):
            if int(sd[key]) != getattr(self, key):
                raise ValueError(f"ReplayBuffer.load_state_dict: {key} is {sd[key]} in the checkpoint, {getattr(self, key)} here")
        size, ptr = int(sd["size"]), int(sd["ptr"])
        for k in self._FIELDS:
            buf = getattr(self, k)
            buf.zero_()
            buf[:size] = sd[k].to(device=self.device, dtype=torch.float32)
        self.size, self.ptr = size, ptr
