"""hydrojax.compiler: the XLA CPU emitter choice made at import, and that it changes only
rounding."""

import ast
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from hydrojax import compiler, teleop

_PROBE = ("import os, hydrojax; print(hydrojax.compiler.APPLIED, "
          "repr(os.environ.get('XLA_FLAGS', '')))")


def _probe(**env):
    e = {k: v for k, v in os.environ.items()
         if k not in ("XLA_FLAGS", "HYDROJAX_XLA_DEFAULTS", compiler.MARK)}
    p = subprocess.run([sys.executable, "-c", _PROBE], env=dict(e, **env), capture_output=True,
                       text=True, check=True)
    applied, flags = p.stdout.split(" ", 1)
    return applied == "True", ast.literal_eval(flags)


def test_classic_emitters_are_chosen_before_the_backend_starts():
    v = compiler._version()
    tested = v is not None and compiler.TESTED[0] <= v < compiler.TESTED[1]
    applied, flags = _probe()
    assert applied == tested
    assert (f"--{compiler.FLAG}=false" in flags) == tested
    # an explicit choice wins, the opt-out is honoured, other flags are kept
    assert _probe(XLA_FLAGS=f"--{compiler.FLAG}=true") == (False, f"--{compiler.FLAG}=true")
    assert _probe(HYDROJAX_XLA_DEFAULTS="0") == (False, "")
    applied, flags = _probe(XLA_FLAGS="--xla_force_host_platform_device_count=2")
    assert flags.startswith("--xla_force_host_platform_device_count=2")
    if tested:  # a child of a hydrojax process inherits hydrojax's setting, not the user's
        ours = f"--{compiler.FLAG}=false"
        assert _probe(XLA_FLAGS=ours, **{compiler.MARK: ours}) == (True, ours)
        assert _probe(XLA_FLAGS=ours) == (False, ours)
    # too late once the backend runs: then nothing is touched
    p = subprocess.run([sys.executable, "-c", "import jax; jax.numpy.zeros(1); " + _PROBE],
                       env={k: v for k, v in os.environ.items()
                            if k not in ("XLA_FLAGS", compiler.MARK)},
                       capture_output=True, text=True, check=True)
    assert p.stdout.startswith("False")


@pytest.mark.skipif(compiler.FLAG not in compiler.BATCHED,
                    reason="the emitter flag is not known to this jaxlib")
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
