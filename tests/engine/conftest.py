"""Engine tests: data folders, and the one list of structures every shared test runs.

A test that takes an argument named ``variant`` is run once per registered structure
variant (``engine.variants()``: array, octree, k3tree, k3tree-k4, and whatever registers
later), with the tests' own toy structure (``toy_structure.SortedKeys``) registered as
well: it appears in the shared tests because it is in the registry, not because a test
names it.
"""
import contextlib
import pathlib

import pytest

import engine
from engine.structures.base import unregister
from toy_structure import SortedKeys

ROOT = pathlib.Path(__file__).resolve().parents[2]
assert pathlib.Path(engine.__file__).resolve().parents[1] == ROOT, (
    f"the engine under test must be this checkout's ({ROOT}), not {engine.__file__}: "
    "run pytest from the repository root")


@contextlib.contextmanager
def toy_registered():
    """Register the toy structure for the block, then take it out of the registry again."""
    engine.register(SortedKeys)
    try:
        yield
    finally:
        unregister(SortedKeys.kind)


def registered_variants() -> tuple:
    """``engine.variants()`` while the toy is registered (what the shared tests run)."""
    with toy_registered():
        return engine.variants()


def pytest_generate_tests(metafunc):
    if "variant" in metafunc.fixturenames:
        metafunc.parametrize("variant", registered_variants(), ids=lambda v: v.name)


@pytest.fixture(autouse=True, scope="module")
def _toy_in_the_registry():
    """Each engine test module runs with the toy registered, and leaves the registry as it
    found it (so tests/service, in the same process, never sees a toy kind)."""
    with toy_registered():
        yield


@pytest.fixture(scope="session")
def data_dir():
    return ROOT / "tests" / "data"


@pytest.fixture(scope="session")
def models_dir():
    return ROOT / "models"
