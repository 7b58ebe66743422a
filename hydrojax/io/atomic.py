"""Files written whole or not at all.

Every file hydrojax writes (logs, run files, figures, summaries, sweep chunks, fit
checkpoints, plant files) goes through ``replacing(path)``: the writer fills a temporary
file in the same folder, which is flushed, synced and renamed over ``path`` only when the
writer returns. A failure (a full disk, an exception, Ctrl-C) leaves the old file, or
none, and removes the temporary one. An ``OSError`` names ``path``, not the temporary
file.
"""

import contextlib
import json
import os
import tempfile


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def replacing(path):
    """Context manager yielding a temporary path to write; on a clean exit it replaces
    ``path``. The temporary name keeps ``path``'s extension (``np.savez`` and
    ``Figure.savefig`` read the format from it)."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    ext = os.path.splitext(base)[1]
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{base}.", suffix=f".tmp{ext}", dir=folder)
    except OSError as e:
        raise OSError(e.errno, e.strerror, path) from None
    os.close(fd)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # as open() would have made it, not mkstemp's 0600
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        _remove(tmp)
        raise OSError(e.errno, e.strerror, path) from None
    except BaseException:
        _remove(tmp)
        raise


def _remove(tmp):
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def write_text(path, text):
    """Write ``text`` (UTF-8) to ``path`` whole or not at all; returns ``path``."""
    with replacing(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(text)
    return os.fspath(path)


def write_json(path, obj, **kw):
    """``json.dump`` of ``obj`` to ``path``, whole or not at all; returns ``path``."""
    return write_text(path, json.dumps(obj, **kw))


def savez(path, **arrays):
    """``np.savez`` to ``path``, whole or not at all; returns ``path``."""
    import numpy as np

    with replacing(path) as tmp:
        np.savez(tmp, **arrays)
    return os.fspath(path)


def savefig(fig, path, **kw):
    """``fig.savefig(path, **kw)``, whole or not at all; returns ``path``."""
    with replacing(path) as tmp:
        fig.savefig(tmp, **kw)
    return os.fspath(path)
