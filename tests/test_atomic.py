"""Files written whole or not at all (hydrojax.io.atomic), and what the commands do when the
disk is full: exit 2 naming the path, no partial file."""

import errno
import json
import os
import subprocess
import sys

import pytest

from hydrojax.cli import main
from hydrojax.io import atomic


def test_a_failed_writer_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "a.json"
    atomic.write_json(path, {"v": 1})
    with pytest.raises(RuntimeError):
        with atomic.replacing(path) as tmp:
            open(tmp, "w").write('{"v": 2, "half')
            raise RuntimeError("killed mid-write")
    assert path.read_text() == '{"v": 1}' and os.listdir(tmp_path) == ["a.json"]


def test_a_full_disk_names_the_path_not_the_temporary(tmp_path, monkeypatch):
    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", full)
    path = tmp_path / "log.npz"
    with pytest.raises(OSError) as e:
        atomic.savez(path, x=[1.0, 2.0])
    assert e.value.filename == str(path) and e.value.errno == errno.ENOSPC
    assert os.listdir(tmp_path) == []


def test_written_files_get_the_umasks_mode(tmp_path):
    old = os.umask(0o022)
    try:
        path = atomic.write_text(tmp_path / "f.toml", "x = 1\n")
    finally:
        os.umask(old)
    assert os.stat(path).st_mode & 0o777 == 0o644


def test_make_log_on_a_full_disk_exits_2_naming_the_path(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(atomic.os, "fsync", lambda fd: (_ for _ in ()).throw(
        OSError(errno.ENOSPC, "No space left on device")))
    out = tmp_path / "poses.csv"
    assert main(["make-log", "--scenario", "poses", "--duration", "0.5", "--out", str(out),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"hydrojax make-log: {out}: No space left on device"
    assert os.listdir(tmp_path) == []


def _tmpfs(path, size="200k"):
    """Mount a small tmpfs at ``path`` (root only); False where it cannot be done."""
    os.makedirs(path, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True)
    return r.returncode == 0


@pytest.mark.slow  # compiles the demo, a sweep and a closed loop
def test_commands_on_a_200kb_tmpfs_leave_no_partial_file(tmp_path):
    """A real full disk: every command that writes exits 2 naming the path, and what is
    left on the disk is whole files only (each a file the command finished)."""
    disk = tmp_path / "tiny"
    if not _tmpfs(disk):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        filler = disk / "filler"
        filler.write_bytes(b"\0" * (200 * 1024 - 4096 * 4))
        env = {**os.environ, "PYTHONPATH": os.path.dirname(os.path.dirname(__file__))}
        log = tmp_path / "poses.csv"
        assert main(["make-log", "--scenario", "poses", "--duration", "1", "--out", str(log),
                     "--quiet"]) == 0
        runs = [["make-log", "--scenario", "poses", "--out", str(disk / "p.csv")],
                ["simulate", "--controller", "kinematic", "--duration", "0.2", "--out",
                 str(disk / "run.npz")],
                ["demo", "--duration", "0.2", "--out", str(disk / "demo")],
                ["sweep", "--controller", "kinematic", "--rho", "6,12", "--duration", "0.2",
                 "--no-passivity", "--out", str(disk / "sweep")],
                ["fit", "--log", str(log), "--params", "inertia", "--resume",
                 str(disk / "ck.npz")]]
        for argv in runs:
            r = subprocess.run([sys.executable, "-c", "from hydrojax.cli import main; "
                                f"raise SystemExit(main({argv + ['--quiet']!r}))"],
                               capture_output=True, text=True, env=env, timeout=600)
            err = r.stderr.strip().splitlines()
            assert r.returncode == 2 and len(err) == 1, (argv, r.stderr)
            assert str(disk) in err[0] and "No space left on device" in err[0], err
        left = [os.path.join(d, f) for d, _, fs in os.walk(disk) for f in fs]
        assert not [f for f in left if os.path.basename(f).startswith(".")], left  # no temps
        for f in left:  # what fitted before the disk filled is whole
            if f.endswith(".json"):
                json.load(open(f))
            elif f.endswith(".csv"):
                assert len(open(f).read().splitlines()) == 3, f  # header and two points
            else:
                assert f == str(filler), f
    finally:
        subprocess.run(["umount", str(disk)], capture_output=True)
