import numpy as np
import pytest

from vicmpc.common.robot import load_robot


@pytest.fixture(scope="session")
def fr3():
    return load_robot("fr3")


@pytest.fixture(scope="session")
def mass1d():
    return load_robot("mass1d")


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)
