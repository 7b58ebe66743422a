import os

# The test process is a program: it chooses XLA CPU's classic emitters for every program it
# compiles (hydrojax.compiler: the closed loops compile 1.2-1.8x faster with them), before
# JAX starts its backend, unless the caller chose otherwise.
from hydrojax import compiler  # noqa: I001  (imports jax, starts no backend)

if compiler.tested() and compiler.FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --{compiler.FLAG}=false".strip()

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import hydrojax as hj  # noqa: E402

# identical programs compiled by different tests (and by the fast and slow runs) are
# compiled once: XLA's persistent cache, kept out of git
_CACHE = os.path.join(os.path.dirname(os.path.dirname(__file__)), ".jax_cache")
hj.configure(compilation_cache=os.environ.get("HYDROJAX_JAX_CACHE", _CACHE))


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
