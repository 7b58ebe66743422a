"""Programs the command line stores between runs (``hydrojax.cli.programs``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hydrojax.cli import programs as cli_programs


def _build(calls):
    def build():
        calls.append(1)
        return lambda x, p: {"y": jnp.sin(x) * p["a"], "n": (x.sum(), p["a"] + 1.0)}
    return build


ARGS = (jnp.linspace(0.0, 1.0, 5), {"a": jnp.asarray(2.0)})


def test_a_stored_program_is_loaded_not_rebuilt_and_gives_the_same_numbers(tmp_path):
    calls = []
    first = cli_programs.stored("f", _build(calls), {"k": 1}, folder=str(tmp_path))(*ARGS)
    assert calls == [1] and len(list(tmp_path.glob("*.xla"))) == 1

    def refuse():
        raise AssertionError("rebuilt although stored")

    again = cli_programs.stored("f", refuse, {"k": 1}, folder=str(tmp_path))(*ARGS)
    for a, b in zip(jax_leaves(first), jax_leaves(again)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(again["y"], np.sin(np.asarray(ARGS[0])) * 2.0, rtol=1e-15)


def jax_leaves(tree):
    return jax.tree_util.tree_leaves(tree)


@pytest.mark.parametrize("change", ["key", "name", "shape", "XLA_FLAGS"])
def test_another_key_name_or_shape_is_another_program(tmp_path, change, monkeypatch):
    """... and so is one compiled under other XLA_FLAGS: its executable may call kernels
    that a process with other flags does not have ("Function ... not found")."""
    calls = []
    cli_programs.stored("f", _build(calls), 1, folder=str(tmp_path))(*ARGS)
    name, key, args = "f", 1, ARGS
    if change == "XLA_FLAGS":
        monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    elif change == "key":
        key = 2
    elif change == "name":
        name = "g"
    else:
        args = (jnp.zeros(6), ARGS[1])
    cli_programs.stored(name, _build(calls), key, folder=str(tmp_path))(*args)
    assert calls == [1, 1] and len(list(tmp_path.glob("*.xla"))) == 2


def test_a_corrupt_stored_program_is_rebuilt(tmp_path):
    calls = []
    cli_programs.stored("f", _build(calls), 0, folder=str(tmp_path))(*ARGS)
    (path,) = tmp_path.glob("*.xla")
    path.write_bytes(path.read_bytes()[:100])
    out = cli_programs.stored("f", _build(calls), 0, folder=str(tmp_path))(*ARGS)
    assert calls == [1, 1] and float(out["n"][1]) == 3.0


def test_an_unwritable_folder_or_no_cache_still_runs(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    out = cli_programs.stored("f", _build([]), 0, folder=str(blocked / "sub"))(*ARGS)
    assert float(out["n"][0]) == pytest.approx(2.5)
    old = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", None)
    try:  # no persistent compilation cache: nothing is stored, each call traces
        calls = []
        cli_programs.stored("f", _build(calls), 0)(*ARGS)
        cli_programs.stored("f", _build(calls), 0)(*ARGS)
    finally:
        jax.config.update("jax_compilation_cache_dir", old)
    assert calls == [1, 1]


def test_a_program_that_calls_back_into_python_runs_and_says_it_is_not_kept(tmp_path):
    def build():
        def f(x):
            y = jax.pure_callback(lambda a: np.asarray(a) * 2.0,
                                  jax.ShapeDtypeStruct(x.shape, x.dtype), x)
            return y + 1.0
        return f

    said = []
    out = cli_programs.stored("cb", build, 0, folder=str(tmp_path), log=said.append)(
        jnp.arange(3.0))
    assert np.allclose(out, [1.0, 3.0, 5.0]) and not list(tmp_path.glob("*.xla"))
    assert any("not kept for the next run: it cannot be serialised" in m for m in said), said


def test_map_compiles_once_and_runs_each_call_as_one_call_would(tmp_path, monkeypatch):
    calls, said = [], []
    monkeypatch.setattr(cli_programs, "_cores", lambda: 2)  # threads even on one core
    run = cli_programs.stored("f", _build(calls), 0, folder=str(tmp_path), log=said.append)
    argss = [(ARGS[0] * k, {"a": jnp.asarray(float(k))}) for k in (1, 2, 3)]
    outs = run.map(argss)
    assert calls == [1] and len(outs) == 3
    for (x, p), out in zip(argss, outs):
        np.testing.assert_array_equal(out["y"], np.sin(np.asarray(x)) * float(p["a"]))
    assert any("3 runs, 2 at a time" in m for m in said), said
    single = cli_programs.stored("f", _build(calls), 0, folder=str(tmp_path))(*argss[2])
    np.testing.assert_array_equal(single["n"][0], outs[2]["n"][0])
    assert calls == [1]
