"""The networks SAC and DDPG use: `EnsembleMLP`, n ReLU MLPs of one shape evaluated in one
batched pass (differentiated by autograd), with a seeded initialisation.

Stacking the members' weights runs both critics in one ``baddbmm`` per layer, where
separate ``nn.Linear`` critics would take a matrix product each; checkpoints and shipped
policies store this layout.

Weights are ``(n, in, out)`` and biases ``(n, 1, out)``: member ``k``'s layer ``i`` is the
``nn.Linear`` with weight ``weights[i][k].T``, initialised as one (PyTorch's default init,
drawn from a given generator; ``head_split`` initialises the last layer as separate
``nn.Linear`` heads of those widths, in order).

``layer_norm=True`` makes each hidden layer ``Linear -> LayerNorm -> ReLU``, the LayerNorm
being ``nn.LayerNorm(width)`` (eps 1e-5, affine, gamma = 1 and beta = 0 at init) with its own
gamma and beta per member, stacked as ``(n, 1, width)`` in ``norm_weights`` / ``norm_biases``.
Off (the default), the net has no such parameters and runs exactly the ops it ran before.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

LN_EPS = 1e-5  # nn.LayerNorm's default


class EnsembleMLP(nn.Module):
    def __init__(self, n: int, sizes, head_split: tuple[int, ...] | None = None, layer_norm: bool = False):
        super().__init__()
        sizes = tuple(int(s) for s in sizes)
        self.n = int(n)
        self.head_split = head_split or (sizes[-1],)
        if sum(self.head_split) != sizes[-1]:
            raise ValueError(f"head_split {head_split} does not add up to the output width {sizes[-1]}")
        self.weights = nn.ParameterList(nn.Parameter(torch.empty(n, i, o)) for i, o in zip(sizes[:-1], sizes[1:]))
        self.biases = nn.ParameterList(nn.Parameter(torch.empty(n, 1, o)) for o in sizes[1:])
        self.layer_norm = bool(layer_norm)
        if self.layer_norm:  # registered after the linear layers: their order in parameters() is unchanged
            self.norm_weights = nn.ParameterList(nn.Parameter(torch.empty(n, 1, o)) for o in sizes[1:-1])
            self.norm_biases = nn.ParameterList(nn.Parameter(torch.empty(n, 1, o)) for o in sizes[1:-1])

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """nn.Linear's default init, member by member and layer by layer, from ``generator``."""
        last = len(self.weights) - 1
        for k in range(self.n):
            for i, (w, b) in enumerate(zip(self.weights, self.biases)):
                fan_in, width = w.shape[1], w.shape[2]
                start = 0
                for rows in self.head_split if i == last else (width,):
                    lin = torch.empty(rows, fan_in)  # drawn as nn.Linear stores it, (out, in)
                    nn.init.kaiming_uniform_(lin, a=math.sqrt(5), generator=generator)
                    bias = torch.empty(rows)
                    nn.init.uniform_(bias, -1.0 / math.sqrt(fan_in), 1.0 / math.sqrt(fan_in), generator=generator)
                    w[k, :, start:start + rows] = lin.T.to(w)
                    b[k, 0, start:start + rows] = bias.to(b)
                    start += rows
        if self.layer_norm:  # nn.LayerNorm's init; draws nothing, so the linear layers' draws are unchanged
            for gamma, beta in zip(self.norm_weights, self.norm_biases):
                gamma.fill_(1.0)
                beta.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in) shared by all members, or (n, B, in) -> (n, B, out). Differentiable."""
        h = x.expand(self.n, *x.shape) if x.dim() == 2 else x
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = torch.baddbmm(b, h, w)
            if i < len(self.weights) - 1:
                if self.layer_norm:
                    h = torch.addcmul(self.norm_biases[i], F.layer_norm(h, h.shape[-1:], eps=LN_EPS),
                                      self.norm_weights[i])
                h = h.relu_()  # in place, one allocation less: no backward needs the pre-activation
        return h
