"""Signal conditioning for the fits: derivatives of measured strokes."""

import numpy as np


def savgol(y, dt, window, order=5):
    """Zero-phase Savitzky–Golay smoothing and first two derivatives of the columns of y
    (a local least-squares polynomial; the ends, window // 2 samples, are dropped)."""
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
