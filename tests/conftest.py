"""Shared fixtures. Tests never read ../shared: everything they need ships or is made here."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before mujoco is imported


@pytest.fixture(scope="session")
def robot():
    from rbfm_sdk.config import load_robot_config

    return load_robot_config()


@pytest.fixture
def one_torch_thread():
    """One torch thread (as training runs): predictable on a shared 2-core machine."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
