"""Fixtures shared by the test modules (plain helpers and the tiny configs are in
tests/helpers.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from tests.helpers import HOPPER_CTOP_300, ctoprl_cli


@pytest.fixture
def restore_threads():
    """torch's thread count as it was before the test (``--threads`` sets it)."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def hopper_run(tmp_path_factory) -> Path:
    """One tiny real cTOP run on Hopper-v5 (helpers.HOPPER_CTOP_300), trained through the
    command line in a subprocess; tests that change it work on a copy."""
    out = tmp_path_factory.mktemp("hopper") / "run"
    proc = ctoprl_cli(*HOPPER_CTOP_300, "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out
