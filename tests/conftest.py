"""Fixtures shared by the test modules (plain helpers and the tiny configs are in
tests/helpers.py)."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture
def restore_threads():
    """torch's thread count as it was before the test (``--threads`` sets it)."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)
