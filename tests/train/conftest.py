"""Fixtures every training test shares."""
from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def one_thread():
    # tiny models: with 2+ threads on a shared machine, synchronisation costs ~10x the work
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
