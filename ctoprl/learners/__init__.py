"""The learners: the registry (:mod:`.registry`) and one module per built-in learner.

Importing this package registers td3, top-td3, ctop, ctop-bias, sac, top-sac and
ctop-sac (each module defines
its ``ENTRY``), in that order: the order ``--help`` lists them in. Only the registry and
these modules (with ``algo/``, the sweep's presets and the paper's published figures)
name a learner by its string; ``tests/test_architecture.py`` enforces it.
"""

from __future__ import annotations

from . import ctop, ctop_bias, ctop_sac, sac, td3, top_sac, top_td3
from .registry import (  # noqa: F401 - the registry's interface
    DEFAULT,
    Learner,
    ReportStyle,
    entries,
    find,
    import_plugins,
    learner,
    learner_options,
    names,
    names_text,
    plugin_modules,
    register,
    unregister,
)

for _module in (td3, top_td3, ctop, ctop_bias, sac, top_sac, ctop_sac):
    register(_module.ENTRY)
