"""Importing hydrojax changes no global state; hydrojax's compiler choices are per program
(hydrojax.numerics.compiler) and change only rounding; float64 is asked for, not assumed."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from hydrojax import teleop
from hydrojax.numerics import compiler

_PROBE = """
import json, os, sys
import matplotlib
before = dict(flags=os.environ.get("XLA_FLAGS"), backend=matplotlib.rcParams["backend"])
import jax
cfg = {k: getattr(jax.config, k) for k in ("jax_enable_x64", "jax_compilation_cache_dir",
                                          "jax_default_matmul_precision")}
import hydrojax, hydrojax.cli.plots, hydrojax.cli, identification
from jax._src import xla_bridge
after = dict(flags=os.environ.get("XLA_FLAGS"), backend=matplotlib.rcParams["backend"])
try:
    hydrojax.default_params()
    err = None
except RuntimeError as e:
    err = str(e)
print(json.dumps(dict(before=before, after=after, cfg_same=cfg == {
    k: getattr(jax.config, k) for k in cfg}, x64=jax.config.jax_enable_x64,
    started=xla_bridge.backends_are_initialized(), err=err,
    env=sorted(k for k in os.environ if k.startswith("HYDROJAX")))))
"""


def _probe(**extra):
    """The probe in a fresh interpreter, its environment free of the settings it checks
    (plus ``extra``)."""
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_ENABLE_X64")}
    p = subprocess.run([sys.executable, "-c", _PROBE], env={**env, **extra},
                       capture_output=True, text=True, check=True)
    return json.loads(p.stdout)


def test_a_users_x64_setting_is_kept():
    """JAX_ENABLE_X64=1 in the environment (as many JAX users keep it): importing hydrojax
    leaves it on, and float64 is there without hydrojax.configure()."""
    r = _probe(JAX_ENABLE_X64="1")
    assert r["x64"] is True and r["cfg_same"] and r["err"] is None


def test_import_changes_no_global_state():
    r = _probe()
    assert r["before"] == r["after"] and r["after"]["flags"] is None
    assert r["cfg_same"] and r["x64"] is False
    assert r["started"] is False  # no backend started: the user may still set XLA_FLAGS
    # the first entry point says what is wrong and how to fix it
    assert "hydrojax.default_params" in r["err"] and "hydrojax.configure()" in r["err"]


def test_options_are_per_program_and_only_where_tested():
    single, batched = compiler.options(), compiler.options(batched=True)
    if compiler.tested() and jax.default_backend() == "cpu":
        assert single == {compiler.FLAG: False}
        assert compiler.FLAG not in batched and set(batched) <= {compiler.WIDTH}
    else:
        assert single == batched == {}


@pytest.mark.slow  # two more closed-loop compilations
@pytest.mark.skipif(compiler.options() == {}, reason="the emitter option is not known here")
def test_both_emitters_give_the_closed_loop_to_rounding():
    c = teleop.Controller(kind="kinematic")
    s = teleop.make_setup(c)

    def run(fusion):
        f = jax.jit(lambda s: teleop.simulate(c, s, 0.05), compiler_options={
            compiler.FLAG: fusion})
        return np.concatenate([np.ravel(a) for a in jax.tree_util.tree_leaves(f(s).y)])

    a, b = run(True), run(False)
    assert np.all(np.isfinite(a))
    scale = np.maximum(np.abs(a), 1e-12 * np.max(np.abs(a)))
    assert np.max(np.abs(a - b) / scale) < 1e-11
