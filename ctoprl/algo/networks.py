"""Stacked MLPs: the weights of many independent networks in one tensor.

A stack of ``n`` MLPs with the same layer sizes is a list of ``(W, b)`` pairs
with ``W`` of shape ``[n, in, out]`` and ``b`` of shape ``[n, out]``. Its
forward pass is one batched matmul per layer (``baddbmm``), so one agent or
ten agents (or the two critics of each agent) cost one kernel launch per layer.
Parameters are plain tensors, not ``nn.Module``s, so that the update can be a
pure function of an explicit state record.

The agent state keeps each stack *flat*: one ``[n, P]`` tensor holds every
layer of every network, and :class:`MLPLayout` cuts it into per-layer views.
One flat tensor makes Adam and the Polyak update one kernel each, and keeps
the compiled update's inputs (and its guard checks) few.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

Params = list[torch.Tensor]  # [W0, b0, W1, b1, ...]


def init_mlp(sizes: tuple[int, ...], generator: torch.Generator,
             dtype: torch.dtype = torch.float32) -> Params:
    """One MLP initialised as ``torch.nn.Linear`` does (uniform +-1/sqrt(fan_in)).

    ``nn.Linear``'s kaiming-uniform with a=sqrt(5) reduces to U(-1/sqrt(in), 1/sqrt(in))
    for the weight, the same bound as for the bias.
    """
    params: Params = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        bound = 1.0 / math.sqrt(fan_in)
        w = (torch.rand(fan_in, fan_out, generator=generator, dtype=dtype) * 2 - 1) * bound
        b = (torch.rand(fan_out, generator=generator, dtype=dtype) * 2 - 1) * bound
        params += [w, b]
    return params


@dataclass(frozen=True)
class MLPLayout:
    """Where each layer of an MLP with these ``sizes`` lies in a flat parameter row."""

    sizes: tuple[int, ...]

    @property
    def shapes(self) -> list[tuple[int, ...]]:
        out: list[tuple[int, ...]] = []
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:]):
            out += [(fan_in, fan_out), (fan_out,)]
        return out

    @property
    def n_params(self) -> int:
        return sum(math.prod(s) for s in self.shapes)

    def unflatten(self, flat: torch.Tensor) -> Params:
        """``flat`` ``[n, P]`` -> views ``[n, in, out]``, ``[n, out]`` (no copies)."""
        rows = flat.shape[0]
        pieces = flat.split([math.prod(s) for s in self.shapes], dim=1)  # one op, not 2L
        return [p.view(rows, *s) for p, s in zip(pieces, self.shapes)]

    def flatten(self, params: Params) -> torch.Tensor:
        """The inverse of :meth:`unflatten`: a contiguous ``[n, P]`` tensor."""
        if [tuple(p.shape[1:]) for p in params] != self.shapes:
            raise ValueError(f"parameters of shapes {[tuple(p.shape) for p in params]} do "
                             f"not fit an MLP of sizes {self.sizes}")
        return torch.cat([p.reshape(p.shape[0], -1) for p in params], dim=1)


def stack_params(per_network: list[Params]) -> Params:
    """Stack same-shaped networks along a new leading axis."""
    return [torch.stack(tensors) for tensors in zip(*per_network)]


def mlp_forward(params: Params, x: torch.Tensor, output_tanh: bool = False,
                hidden_dtype: torch.dtype | None = None) -> torch.Tensor:
    """Forward a stack: ``x`` is ``[n, batch, in]``; returns ``[n, batch, out]``.

    With ``hidden_dtype=torch.bfloat16`` the matmuls between hidden layers (256x256 by
    default: nearly all the FLOPs) run in bf16 (AMX on CPUs, tensor cores on GPUs), while
    the weights stay f32 masters. The input layer (a few dozen inputs, too thin for AMX:
    bf16 there made the whole update ~14% slower on this project's 2-core CPU), the output
    layer and everything after it stay f32.
    """
    n_layers = len(params) // 2
    for i in range(n_layers):
        w, b = params[2 * i], params[2 * i + 1]
        if hidden_dtype is not None and 0 < i < n_layers - 1:
            x = torch.bmm(x.to(hidden_dtype), w.to(hidden_dtype)).float()
        else:
            x = torch.bmm(x, w)
        # bmm then a separate bias add: inductor fuses the add (and its gradient) into the
        # ReLU kernel, where baddbmm would first copy the bias into the output.
        x = x + b.unsqueeze(1)
        if i < n_layers - 1:
            x = torch.relu(x)
    return torch.tanh(x) if output_tanh else x
