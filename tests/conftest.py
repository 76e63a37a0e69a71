"""Shared fixtures: robots are loaded once; real data is read from ../shared/data when it is there."""

from __future__ import annotations

from pathlib import Path

import pytest

from kinematics.robot import load_robot
from kinematics.threads import limit_blas_threads

limit_blas_threads()  # one BLAS thread, as in the product (kinematics/threads.py)

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def kr360():
    return load_robot("kr360-rail")


@pytest.fixture(scope="session")
def ur10():
    return load_robot("ur10-tmac")


@pytest.fixture(scope="session")
def tiago():
    return load_robot("tiago-hand")


def data_file(rel: str) -> Path:
    path = DATA / rel
    if not path.is_file():
        pytest.skip(f"real data {path} is not present")
    return path
