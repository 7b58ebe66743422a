import os

import jax
import numpy as np
import pytest

import hydrojax as hj

# identical programs compiled by different tests (and by the fast and slow runs) are
# compiled once: XLA's persistent cache, kept out of git
_CACHE = os.path.join(os.path.dirname(os.path.dirname(__file__)), ".jax_cache")
jax.config.update("jax_compilation_cache_dir", os.environ.get("HYDROJAX_JAX_CACHE", _CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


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
