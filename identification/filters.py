"""Signal conditioning for the fits: derivatives of measured strokes."""

import numpy as np


def savgol(y, dt, window, order=5):
    """Zero-phase Savitzky–Golay smoothing and first two derivatives of the columns of y.

    ``y``: (N, channels) samples ``dt`` apart; ``window``: the fitting window in samples
    (odd; an even one is used as ``window + 1``), at least ``order + 1``; ``order``: the
    local polynomial's degree. Returns ``(y_smooth, dy/dt, d²y/dt²)``, each
    ``(N − 2h, channels)`` with ``h = window // 2``: the first and last h samples have no
    centred window and are dropped, so the outputs align with ``y[h:N - h]``.
    """
    y = np.asarray(y, dtype=float)
    if y.ndim != 2:
        raise ValueError(f"savgol: y: expected (samples, channels), got shape {y.shape}")
    if not (isinstance(window, (int, np.integer)) and order + 1 <= window < y.shape[0]):
        raise ValueError(f"savgol: window: expected an integer number of samples in "
                         f"[{order + 1}, {y.shape[0]}), got {window!r}")
    h = window // 2
    k = np.arange(-h, h + 1) * dt
    V = np.vander(k, order + 1, increasing=True)
    P = np.linalg.pinv(V)  # rows: coefficients of 1, t, t^2 at the window centre
    out = []
    for row, fact in ((0, 1.0), (1, 1.0), (2, 2.0)):
        c = fact * P[row][::-1]
        out.append(np.stack([np.convolve(y[:, j], c, mode="valid")
                             for j in range(y.shape[1])], axis=-1))
    return out
