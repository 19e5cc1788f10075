"""Shared test setup: deterministic, quiet, and polite to a 2-core machine."""

import os

os.environ.setdefault("MALLOC_ARENA_MAX", "2")

import pytest
import torch as th


@pytest.fixture(autouse=True)
def _seed_torch():
    th.manual_seed(0)
    yield
