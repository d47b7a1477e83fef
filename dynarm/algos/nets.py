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

``Stack`` runs the nets of K agents (one net each, of one shape) in the same pass: their
members side by side, as the critics of one agent are.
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
        return self.run(x.expand(self.n, *x.shape) if x.dim() == 2 else x, self.parameter_lists())

    def parameter_lists(self) -> tuple[list[torch.Tensor], ...]:
        """weights, biases, norm_weights, norm_biases (the last two empty without LayerNorm)."""
        norms = (list(self.norm_weights), list(self.norm_biases)) if self.layer_norm else ([], [])
        return list(self.weights), list(self.biases), *norms

    def run(self, h: torch.Tensor, params: tuple[list[torch.Tensor], ...], nets: int = 1) -> torch.Tensor:
        """This net's layers with parameters ``params`` (as :meth:`parameter_lists` orders them,
        ``nets`` nets' members stacked along dim 0) on ``h`` (members, B, in)."""
        weights, biases, norm_weights, norm_biases = params
        for i, (w, b) in enumerate(zip(weights, biases)):
            if nets > 1 and self.n == 1 and w.shape[-1] == 1:
                # One member with one output column: alone, the product takes another kernel (and
                # rounds otherwise) than as one of several, so each net takes its own here.
                h = torch.cat([torch.baddbmm(*x) for x in zip(b.split(1), h.split(1), w.split(1))])
            else:
                h = torch.baddbmm(b, h, w)
            if i < len(weights) - 1:
                if self.layer_norm:
                    h = torch.addcmul(norm_biases[i], F.layer_norm(h, h.shape[-1:], eps=LN_EPS), norm_weights[i])
                h = h.relu_()  # in place, one allocation less: no backward needs the pre-activation
        return h


class Stack:
    """K nets of one shape (one per agent) run as one: their members' parameters concatenated along
    dim 0, so one ``baddbmm`` per layer computes every agent's members. The concatenation is a copy
    that autograd differentiates back to each net's own parameters (a single net's are used as they
    are); build a Stack after each optimizer step, as it holds the weights of its making. Each
    agent's slice of a product is computed as it would be alone, so an agent's numbers do not
    depend on which others share the stack (tests/test_batched_seeds.py)."""

    def __init__(self, nets: list[EnsembleMLP]):
        self.net, self.k = nets[0], len(nets)
        lists = [net.parameter_lists() for net in nets]
        self.params = lists[0] if self.k == 1 else tuple(
            [torch.cat(ps) for ps in zip(*(lst[j] for lst in lists))] for j in range(4))

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """(K, B, in), agent k's input shared by its n members -> (K, n, B, out)."""
        K, B, n = x.shape[0], x.shape[1], self.net.n
        h = x.unsqueeze(1).expand(K, n, B, x.shape[2]).reshape(K * n, B, x.shape[2])
        out = self.net.run(h, self.params, self.k)
        return out.view(K, n, B, out.shape[-1])
