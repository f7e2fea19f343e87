import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def data_dir():
    return ROOT / "tests" / "data"


@pytest.fixture(scope="session")
def models_dir():
    return ROOT / "models"
