"""Adam as ``torch.optim.Adam(fused=True)`` computes it, without ``torch.optim``.

Hand-written because building any ``torch.optim`` optimizer imports ``torch._dynamo``
(``Optimizer.add_param_group`` is wrapped by ``torch._disable_dynamo``, which imports it on
first call): 1–3 CPU seconds of every training start-up, for a compiler a run of eager step math
never uses. The update is the same ATen kernel torch.optim's fused path calls
(``torch._fused_adam_``, after ``torch._foreach_add_`` on the step counts), so the numbers are
torch.optim's bit for bit, and the state dict is torch.optim.Adam's, so checkpoints load either
way; tests/test_adam.py checks both against torch.optim.Adam.
"""

from __future__ import annotations

from collections import defaultdict

import torch

# torch.optim.Adam's defaults, in the keys its state dict's param group holds; only lr is ours.
GROUP_DEFAULTS = {"betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0, "amsgrad": False, "maximize": False,
                  "foreach": None, "capturable": False, "differentiable": False, "fused": True,
                  "decoupled_weight_decay": False}
STATE_KEYS = ("step", "exp_avg", "exp_avg_sq")


class Adam:
    """One parameter group with Adam's defaults but ``lr``. What dynarm uses of
    ``torch.optim.Optimizer``: ``param_groups`` (one), ``state`` (per parameter, lazily created,
    as torch.optim keeps it), ``step()`` over the parameters that have a gradient,
    ``state_dict()`` and ``load_state_dict()``."""

    def __init__(self, params, lr: float):
        params = list(params)
        for p in params:
            if not torch.is_floating_point(p) or p.device.type not in ("cpu", "cuda"):
                raise ValueError(f"Adam: fused updates need floating-point CPU or CUDA parameters, not {p.dtype} "
                                 f"on {p.device.type}")
        self.param_groups = [{"lr": float(lr), **GROUP_DEFAULTS, "params": params}]
        self.state: defaultdict[torch.Tensor, dict] = defaultdict(dict)

    @torch.no_grad()
    def step(self) -> None:
        group = self.param_groups[0]
        beta1, beta2 = group["betas"]
        by_kind: dict[tuple, list[torch.Tensor]] = {}
        for p in group["params"]:
            if p.grad is not None:
                by_kind.setdefault((p.device, p.dtype), []).append(p)
        for params in by_kind.values():
            states = [self._state(p) for p in params]
            steps = [s["step"] for s in states]
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(params, [p.grad for p in params], [s["exp_avg"] for s in states],
                               [s["exp_avg_sq"] for s in states], [], steps, amsgrad=False, lr=group["lr"],
                               beta1=beta1, beta2=beta2, weight_decay=group["weight_decay"], eps=group["eps"],
                               maximize=False, grad_scale=None, found_inf=None)

    def _state(self, p: torch.Tensor) -> dict:
        """``p``'s state, created as torch.optim's fused Adam creates it (the step a float32 on p's device)."""
        s = self.state[p]
        if not s:
            s["step"] = torch.zeros((), dtype=torch.float32, device=p.device)
            s["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
            s["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        return s

    def state_dict(self) -> dict:
        """torch.optim's format: state keyed by the parameter's index, the group's params as indices."""
        params = self.param_groups[0]["params"]
        index = {id(p): i for i, p in enumerate(params)}
        group = {k: v for k, v in self.param_groups[0].items() if k != "params"}
        return {"state": {index[id(p)]: s for p, s in self.state.items()},
                "param_groups": [{**group, "params": list(range(len(params)))}]}

    def load_state_dict(self, sd: dict) -> None:
        """Load a state dict of this class or of torch.optim.Adam (fused, foreach or single-tensor):
        the saved group's settings replace ours, as torch.optim's load does; the state becomes a new
        dict of copies on each parameter's device."""
        params = self.param_groups[0]["params"]
        groups = sd["param_groups"]
        if len(groups) != 1 or len(groups[0]["params"]) != len(params):
            raise ValueError(f"Adam.load_state_dict: the saved optimizer has {[len(g['params']) for g in groups]} "
                             f"parameters per group, this one one group of {len(params)}")
        if groups[0].get("amsgrad") or groups[0].get("maximize") or groups[0].get("decoupled_weight_decay"):
            raise ValueError("Adam.load_state_dict: the saved optimizer uses amsgrad, maximize or decoupled weight "
                             "decay, which this Adam does not")
        position = {saved: i for i, saved in enumerate(groups[0]["params"])}
        self.param_groups = [{**{k: v for k, v in groups[0].items() if k != "params"}, "params": params}]
        self.state = defaultdict(dict)
        for saved, s in sd["state"].items():
            p = params[position[saved]]
            self.state[p] = {"step": s["step"].to(dtype=torch.float32, device=p.device).clone(),
                             **{k: s[k].to(dtype=p.dtype, device=p.device).clone() for k in STATE_KEYS[1:]}}
