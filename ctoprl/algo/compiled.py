"""A pure tensor function compiled by inductor without dynamo: no guards per call.

``torch.compile`` runs every call through dynamo's frame hook, its guard checks, a
config patch for the ``options`` and the flattening of nested inputs: ~0.1-0.2 ms per
call on this project's 2-core CPU, 7-12% of a TD3 update (measured side by side in one
process). The update is a pure function whose inputs keep their shapes for the whole
run, so it is traced once per input signature with ``make_fx`` (fake tensors: nothing is
computed while tracing) and the traced graph is handed to inductor directly
(``torch._inductor.compile``). The result is the same inductor code that
``torch.compile`` produces from the same graph (bit-identical updates, measured), called
after one dictionary lookup.

What dynamo's guards did is done here by the lookup key: the Python-valued switches and
every input's shape, dtype and device (or its absence). Nothing else about the inputs
can change the traced graph of a function without data-dependent control flow, which
the update does not have.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch.fx.experimental.proxy_tensor import make_fx


class DirectCompiled:
    """``fn(*inputs, **switches) -> dict[str, Tensor]`` compiled per input signature.

    ``inputs``: tensors, or None for an absent input; ``switches``: hashable Python
    values the trace branches on (``update_actor``). Returns what ``fn`` returns: a dict
    of fresh tensors."""

    def __init__(self, fn: Callable[..., dict[str, torch.Tensor]],
                 options: dict[str, Any] | None = None):
        self.fn, self.options = fn, dict(options or {})
        self.entries: dict[tuple, tuple[Callable, tuple[str, ...]]] = {}

    def __call__(self, *inputs: torch.Tensor | None, **switches: Any) -> dict[str, torch.Tensor]:
        key = (tuple(switches.items()),
               tuple(None if x is None else (x.shape, x.dtype, x.device) for x in inputs))
        entry = self.entries.get(key)
        if entry is None:
            entry = self.entries[key] = self._compile(inputs, switches)
        compiled, names = entry
        return dict(zip(names, compiled(*[x for x in inputs if x is not None])))

    def _compile(self, inputs: tuple[torch.Tensor | None, ...],
                 switches: dict[str, Any]) -> tuple[Callable, tuple[str, ...]]:
        names: list[tuple[str, ...]] = []
        present = [x is not None for x in inputs]

        def flat_fn(*tensors: torch.Tensor) -> list[torch.Tensor]:
            given = iter(tensors)
            out = self.fn(*[next(given) if p else None for p in present], **switches)
            names.append(tuple(out))
            return list(out.values())

        tensors = [x for x in inputs if x is not None]
        graph = make_fx(flat_fn, tracing_mode="fake")(*tensors)
        # A semi-private entry point (what torch.compile's inductor backend is built on),
        # used at the torch version of the lock; tests/test_learner.py checks the compiled
        # update against the eager one.
        return torch._inductor.compile(graph, tensors, options=self.options), names[-1]
