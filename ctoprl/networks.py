"""Stacked MLPs: the weights of many independent networks in one tensor.

A stack of ``n`` MLPs with the same layer sizes is a list of ``(W, b)`` pairs
with ``W`` of shape ``[n, in, out]`` and ``b`` of shape ``[n, out]``. Its
forward pass is one batched matmul per layer (``baddbmm``), so one agent or
ten agents (or the two critics of each agent) cost one kernel launch per layer.
Parameters are plain tensors, not ``nn.Module``s, so that the update can be a
pure function of an explicit state record.
"""

from __future__ import annotations

import math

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


def stack_params(per_network: list[Params]) -> Params:
    """Stack same-shaped networks along a new leading axis."""
    return [torch.stack(tensors) for tensors in zip(*per_network)]


def unstack_params(params: Params, index: int) -> Params:
    return [p[index].clone() for p in params]


def mlp_forward(params: Params, x: torch.Tensor, output_tanh: bool = False,
                hidden_dtype: torch.dtype | None = None) -> torch.Tensor:
    """Forward a stack: ``x`` is ``[n, batch, in]``; returns ``[n, batch, out]``.

    With ``hidden_dtype=torch.bfloat16`` the hidden layers' matmuls run in bf16
    (AMX on CPUs, tensor cores on GPUs) while the weights stay f32 masters and
    the output layer and everything after it stays f32.
    """
    n_layers = len(params) // 2
    for i in range(n_layers):
        w, b = params[2 * i], params[2 * i + 1]
        last = i == n_layers - 1
        if hidden_dtype is not None and not last:
            x = torch.baddbmm(b.to(hidden_dtype).unsqueeze(1), x.to(hidden_dtype),
                              w.to(hidden_dtype)).float()
        else:
            x = torch.baddbmm(b.unsqueeze(1), x, w)
        if not last:
            x = torch.relu(x)
    return torch.tanh(x) if output_tanh else x
