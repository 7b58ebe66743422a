import contextlib
import os

import jax
import numpy as np
import pytest

import hydrojax as hj

# identical programs compiled by different tests (and by the fast and slow runs) are
# compiled once: XLA's persistent cache, kept out of git
_CACHE = os.path.join(os.path.dirname(os.path.dirname(__file__)), ".jax_cache")
hj.configure(compilation_cache=os.environ.get("HYDROJAX_JAX_CACHE", _CACHE))


@contextlib.contextmanager
def _compile_events():
    events = []

    def listen(event, duration, **_):
        if event.startswith("/jax/core/compile/"):
            events.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield events
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


@pytest.fixture
def compile_events():
    """``with compile_events() as events:``: the list of JAX's compilation events (traces,
    lowerings, compiles) while inside."""
    return _compile_events


@pytest.fixture(scope="session")
def params():
    return hj.default_params()


@pytest.fixture
def rng():
    return np.random.default_rng(20041)


DRAWN = {"valve": ("KQ", "Omega1", "Omega12", "Gamma"),
         "actuator": ("A1", "A2", "V1", "V2", "beta"),
         "backhoe": ("psi", "phi", "viscous", "coulomb")}


def drawn_params(params, rng, spread=2.0):
    """``params`` with every element of the fields in ``DRAWN`` scaled by its own factor in
    [1/spread, spread]: no two parameters equal by accident (the defaults have V1 = V2 and
    equal gains per orifice, which hide a swapped index)."""
    import dataclasses

    out = params
    for group, names in DRAWN.items():
        sub = getattr(out, group)
        sub = dataclasses.replace(sub, **{
            n: np.asarray(getattr(sub, n)) * np.exp(rng.uniform(
                -np.log(spread), np.log(spread), np.shape(getattr(sub, n))))
            for n in names})
        out = dataclasses.replace(out, **{group: sub})
    return out


@pytest.fixture(params=["nominal", "drawn"])
def any_params(request, params):
    """The nominal parameters, and a draw of them with no two values equal."""
    if request.param == "nominal":
        return params
    return drawn_params(params, np.random.default_rng(7))


def rel_excess(lhs, rhs, *terms):
    """(lhs - rhs) relative to the size of the terms involved (a roundoff yardstick)."""
    scale = sum(np.abs(np.asarray(t)) for t in (lhs, rhs) + terms) + 1e-300
    return (np.asarray(lhs) - np.asarray(rhs)) / scale
