"""The networks SAC and DDPG use: `EnsembleMLP`, n ReLU MLPs of one shape evaluated in one
batched pass, with a hand-written backward and a seeded initialisation.

Why by hand: on the CPU an update of SAC's networks is sixteen 256-wide matrix products
plus many small element-wise ops, and autograd's bookkeeping, fresh allocations and the
critics' weight gradients in the actor step (never used) cost about as much again
(``python -m dynarm.bench updates`` prints the ratio to a plain autograd loop). Stacking
the members' weights runs both critics in one ``baddbmm``; activations and gradients live
in reused buffers; the backward computes only the gradients asked for.
``tests/test_algos.py`` checks forward and backward against autograd.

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
from torch.ops import aten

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
        self._work: dict = {}  # reused activation / gradient buffers, by name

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
                h = h.relu_()  # in place: its input is no longer needed, by the backward either
        return h

    def _buffer(self, key, shape, like: torch.Tensor) -> torch.Tensor:
        buf = self._work.get(key)
        if buf is None or buf.shape != shape or buf.device != like.device or buf.dtype != like.dtype:
            buf = self._work[key] = torch.empty(shape, dtype=like.dtype, device=like.device)
        return buf

    @torch.no_grad()
    def forward_cached(self, x: torch.Tensor, key: str):
        """Forward without autograd, keeping what :meth:`backward` needs: ``(out, acts)``,
        ``acts[i]`` = layer ``i``'s input. Buffers are named by ``key`` and overwritten by
        the next call with that key; with ``layer_norm`` they also hold each hidden layer's
        y_hat and r (see :meth:`_normalise`), which :meth:`backward` reads by the same key."""
        acts, h = [x], (x.expand(self.n, *x.shape) if x.dim() == 2 else x)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = torch.baddbmm(b, h, w, out=self._buffer((key, i), (self.n, h.shape[1], w.shape[2]), h))
            if i < last:
                if self.layer_norm:
                    h = self._normalise(h, i, key)
                h.relu_()
                acts.append(h)
        return h, acts

    def _normalise(self, y: torch.Tensor, i: int, key: str) -> torch.Tensor:
        """Hidden layer ``i``'s LayerNorm, in place in its pre-activation ``y`` (n, B, w):
        z = gamma y_hat + beta, y_hat = (y - mean) r, r = 1 / sqrt(var + eps), mean and biased var
        over the features. Keeps y_hat and r for the backward."""
        # Element-wise ops into buffers: faster on the CPU than aten's fused kernel (which
        # also allocates) and than var_mean.
        y_c = y.sub_(y.mean(-1, keepdim=True))
        norm = torch.linalg.vector_norm(y_c, dim=-1, keepdim=True)  # sqrt(w var)
        r = self._work[(key, "r", i)] = norm.mul_(norm).mul_(1.0 / y.shape[-1]).add_(LN_EPS).rsqrt_()
        y_hat = torch.mul(y_c, r, out=self._buffer((key, "y_hat", i), y.shape, y))
        return torch.addcmul(self.norm_biases[i], y_hat, self.norm_weights[i], out=y)

    @torch.no_grad()
    def backward(self, acts: list[torch.Tensor], grad_out: torch.Tensor, key: str, *,
                 param_grads: bool = True, input_grad: bool = False) -> torch.Tensor | None:
        """Back-propagate ``grad_out`` = dL/d(out) (n, B, out) of :meth:`forward_cached`.

        ``param_grads``: write dL/dW and dL/db into the parameters' ``.grad`` (overwriting).
        Returns dL/dx when ``input_grad`` (summed over members when x was shared), else None.
        """
        g = grad_out
        for i in reversed(range(len(self.weights))):
            a = acts[i]
            if param_grads:
                w, b = self.weights[i], self.biases[i]
                if w.grad is None:
                    w.grad, b.grad = torch.empty_like(w), torch.empty_like(b)
                a3 = a.expand(self.n, *a.shape) if a.dim() == 2 else a
                torch.bmm(a3.transpose(1, 2), g, out=w.grad)
                torch.sum(g, 1, keepdim=True, out=b.grad)
            if i > 0:
                gh = self._buffer((key, "grad", i), (self.n, g.shape[1], self.weights[i].shape[1]), g)
                torch.bmm(g, self.weights[i].transpose(1, 2), out=gh)
                g = aten.threshold_backward.grad_input(gh, a, 0, grad_input=gh)  # ReLU': 0 where the activation is 0
                if self.layer_norm:
                    g = self._normalise_backward(g, i - 1, key, param_grads)
            elif input_grad:
                grad_in = torch.bmm(g, self.weights[0].transpose(1, 2))
                return grad_in.sum(0) if a.dim() == 2 else grad_in
        return None

    def _normalise_backward(self, g: torch.Tensor, i: int, key: str, param_grads: bool) -> torch.Tensor:
        """dL/dz (n, B, w) of hidden layer ``i``'s LayerNorm output z = gamma y_hat + beta -> dL/dy,
        in place in ``g``. With g_hat = gamma dL/dz = dL/dy_hat:
        dL/dy = r (g_hat - mean(g_hat) - y_hat mean(g_hat y_hat)), means over the features;
        dL/dgamma = sum_B dL/dz y_hat, dL/dbeta = sum_B dL/dz (written when ``param_grads``)."""
        y_hat, r = self._work[(key, "y_hat", i)], self._work[(key, "r", i)]
        gamma, product = self.norm_weights[i], self._buffer((key, "grad_norm", i), g.shape, g)
        if param_grads:
            beta = self.norm_biases[i]
            if gamma.grad is None:
                gamma.grad, beta.grad = torch.empty_like(gamma), torch.empty_like(beta)
            torch.sum(torch.mul(g, y_hat, out=product), 1, keepdim=True, out=gamma.grad)
            torch.sum(g, 1, keepdim=True, out=beta.grad)
        g_hat = g.mul_(gamma)
        mean_g_hat_y_hat = torch.mul(g_hat, y_hat, out=product).mean(-1, keepdim=True)
        return g_hat.sub_(g_hat.mean(-1, keepdim=True)).addcmul_(y_hat, mean_g_hat_y_hat, value=-1.0).mul_(r)
