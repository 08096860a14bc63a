"""Zero-phase Butterworth band-pass in numpy (what ``osc_rms_mhz`` filters with).

The same filter as scipy.signal's ``butter(N, band, "bandpass", output="sos")`` applied
with ``sosfiltfilt`` (odd extension, steady-state initial conditions), without importing
scipy.signal, which costs half a second in every process that writes a summary.
"""

from __future__ import annotations

import numpy as np


def butter_bandpass_sos(order: int, low: float, high: float) -> np.ndarray:
    """Second-order sections (rows b0 b1 b2 1 a1 a2) of a digital Butterworth band-pass of
    ``order`` (2 * order poles) with edges ``low`` < ``high`` as fractions of Nyquist.

    Analog prototype, band-pass transformation and bilinear map with pre-warped edges
    (Oppenheim & Schafer 7.1; the steps of scipy's buttap, lp2bp_zpk, bilinear_zpk).
    """
    if not 0.0 < low < high < 1.0:
        raise ValueError(f"band edges must satisfy 0 < low < high < 1 (got {low}, {high})")
    proto = -np.exp(1j * np.pi * np.arange(-order + 1, order, 2) / (2 * order))
    w_low, w_high = 4.0 * np.tan(np.pi * np.array([low, high]) / 2.0)  # fs = 2: 2 fs tan(pi w/fs)
    bw, w0 = w_high - w_low, np.sqrt(w_low * w_high)
    p_lp = proto * bw / 2.0
    root = np.sqrt(p_lp**2 - w0**2)
    poles_s = np.concatenate([p_lp + root, p_lp - root])
    gain_s = bw**order  # and `order` zeros at s = 0
    poles_z = (4.0 + poles_s) / (4.0 - poles_s)
    gain = gain_s * np.real(4.0**order / np.prod(4.0 - poles_s))
    # zeros: `order` at z = 1 (from s = 0) and `order` at z = -1 (from s = infinity): each
    # section takes one of each, (1 - z^-2), and one conjugate pair of poles
    upper = poles_z[np.imag(poles_z) > 0]
    if len(upper) != order:
        raise ValueError(f"order {order} band-pass has poles on the real axis")
    sos = np.zeros((order, 6))
    sos[:, 0], sos[:, 2] = 1.0, -1.0
    sos[:, 3], sos[:, 4], sos[:, 5] = 1.0, -2.0 * upper.real, np.abs(upper) ** 2
    sos[0, :3] *= gain
    return sos


def _steady_state(sos: np.ndarray) -> np.ndarray:
    """Initial states (n_sections, 2) of the cascade in steady state under a unit step."""
    zi = np.zeros((len(sos), 2))
    scale = 1.0
    for s, (b0, b1, b2, _, a1, a2) in enumerate(sos):
        rhs = np.array([b1 - a1 * b0, b2 - a2 * b0])
        zi[s] = scale * np.linalg.solve(np.array([[1.0 + a1, -1.0], [a2, 1.0]]), rhs)
        scale *= (b0 + b1 + b2) / (1.0 + a1 + a2)
    return zi


def _cascade(sos: np.ndarray, x: list[float], zi: np.ndarray) -> list[float]:
    """One channel through the sections (transposed direct form II), from states zi."""
    y = x
    for (b0, b1, b2, _, a1, a2), (z1, z2) in zip(sos.tolist(), zi.tolist(), strict=True):
        out = []
        append = out.append
        for v in y:
            w = b0 * v + z1
            z1 = b1 * v - a1 * w + z2
            z2 = b2 * v - a2 * w
            append(w)
        y = out
    return y


def _cascade_columns(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """Every column of x (samples along axis 0) through the sections at once, from states
    zi (n_sections, 2, channels): ``_cascade``'s operations, elementwise over channels."""
    y = x
    for (b0, b1, b2, _, a1, a2), (z1, z2) in zip(sos.tolist(), zi, strict=True):
        out = np.empty_like(y)
        for i, v in enumerate(y):
            w = b0 * v + z1
            z1 = b1 * v - a1 * w + z2
            z2 = b2 * v - a2 * w
            out[i] = w
        y = out
    return y


# channels from which one pass over time with numpy rows beats a Python loop per channel
COLUMNS_AT_ONCE = 32


def sosfiltfilt(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Forward-backward filtering of x along axis 0 (each column a channel), with scipy's
    default padding: odd extension by 3 (2 n_sections + 1) samples."""
    x = np.asarray(x, float)
    squeeze = x.ndim == 1
    x2 = x[:, None] if squeeze else x
    pad = 3 * (2 * len(sos) + 1)
    if len(x2) <= pad:
        raise ValueError(f"the signal needs more than {pad} samples (has {len(x2)})")
    ext = np.concatenate([2 * x2[:1] - x2[pad:0:-1], x2, 2 * x2[-1:] - x2[-2:-pad - 2:-1]])
    zi = _steady_state(sos)
    if x2.shape[1] >= COLUMNS_AT_ONCE:  # the same numbers, channel for channel
        fwd = _cascade_columns(sos, ext, zi[:, :, None] * ext[0])
        back = _cascade_columns(sos, fwd[::-1], zi[:, :, None] * fwd[-1])
        return back[::-1][pad:-pad]
    out = np.empty_like(x2)
    for c in range(x2.shape[1]):
        col = ext[:, c]
        fwd = _cascade(sos, col.tolist(), zi * col[0])
        back = _cascade(sos, fwd[::-1], zi * fwd[-1])
        out[:, c] = back[::-1][pad:-pad]
    return out[:, 0] if squeeze else out
