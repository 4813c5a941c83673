"""The gradient of an update's objective: ``torch.func.grad`` where the update is traced
(``make_fx`` for :class:`~ctoprl.algo.compiled.DirectCompiled`, or ``torch.compile``), and
``torch.autograd.grad`` where it runs eager.

Both run the same backward formulas in the same autograd engine, so the gradients are the
same bits (tests/test_autodiff.py). Eager, functorch's transform adds an interpreter layer
to every op of the forward and backward passes: ``bench/autodiff_ab.py`` (one thread, Zen 3)
timed an eager update of 8-unit networks at 1.46x (TD3) and 1.48x (TOP) the autograd one's
time, of 256-unit networks at batch 256 at 1.11x and 1.34x. The tests' tiny runs are eager.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch.utils._pytree import tree_flatten, tree_map, tree_unflatten


def grad_with_aux(objective: Callable[..., tuple[torch.Tensor, Any]],
                  traced: bool) -> Callable[..., tuple[Any, Any]]:
    """``torch.func.grad(objective, has_aux=True)`` (``traced``), or its eager equal:
    ``g(params, *args) -> (d objective / d params, aux)``, ``params`` a tree of tensors,
    ``aux`` returned detached."""
    if traced:
        return torch.func.grad(objective, has_aux=True)

    def eager_grad(params: Any, *args: Any) -> tuple[Any, Any]:
        leaves, tree = tree_flatten(params)
        leaves = [p.detach().requires_grad_() for p in leaves]
        with torch.enable_grad():
            loss, aux = objective(tree_unflatten(leaves, tree), *args)
        grads = torch.autograd.grad(loss, leaves)
        return (tree_unflatten(list(grads), tree),
                tree_map(lambda t: t.detach() if isinstance(t, torch.Tensor) else t, aux))

    return eager_grad
