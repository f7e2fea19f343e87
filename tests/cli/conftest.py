"""Fixtures for the command-line tests: the teapot and its small grid, loaded once."""

from __future__ import annotations

import pytest

import engine

from cli_support import RESOLUTION, TEAPOT


@pytest.fixture(scope="session")
def teapot():
    return engine.load_mesh(TEAPOT)


@pytest.fixture(scope="session")
def teapot_grid(teapot):
    return engine.voxelize(teapot, RESOLUTION)
