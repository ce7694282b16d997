"""Shared fixtures. Tests never read ../shared: everything they need ships or is made here."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # headless; must be set before mujoco is imported


@pytest.fixture(scope="session")
def robot():
    from rbfm_sdk.config import load_robot_config

    return load_robot_config()
