import numpy as np
import pytest

import hydrojax as hj


@pytest.fixture(scope="session")
def params():
    return hj.default_params()


@pytest.fixture
def rng():
    return np.random.default_rng(20041)


def rel_excess(lhs, rhs, *terms):
    """(lhs - rhs) relative to the size of the terms involved (a roundoff yardstick)."""
    scale = sum(np.abs(np.asarray(t)) for t in (lhs, rhs) + terms) + 1e-300
    return (np.asarray(lhs) - np.asarray(rhs)) / scale
