"""Temporal filters on joint trajectories, numpy only (the add-on ships without scipy).

- ``butterworth_sos``: a digital Butterworth low-pass as second-order sections (bilinear
  transform with the cutoff pre-warped, so the -3 dB point is exactly ``cutoff_hz``);
- ``filtfilt``: forward-backward filtering, zero phase, with odd-reflection edge padding
  and steady-state initial conditions (as scipy.signal.filtfilt's default), so the ends
  neither ring nor droop; per-channel cutoffs in one pass;
- ``one_euro``: the One Euro filter (Casiez et al. 2012), causal, adaptive cutoff.

Arrays are (T, ...) with time on axis 0; NaN-free input is required (fill gaps first).
"""
from __future__ import annotations

import numpy as np

from ..parallel import split_parts, thread_map

# fewest samples (channels x FFT length) per stretch of channels run on its own thread
FFT_SPLIT = 500_000


def butterworth_sos(cutoff_hz: float, fs_hz: float, order: int = 2) -> np.ndarray:
    """(n_sections, 6) rows [b0, b1, b2, 1, a1, a2] of a low-pass Butterworth filter."""
    if not 0 < cutoff_hz < fs_hz / 2:
        raise ValueError(f"cutoff {cutoff_hz} Hz must be in (0, {fs_hz / 2}) for fs {fs_hz}")
    if order < 1:
        raise ValueError("order must be >= 1")
    K = np.tan(np.pi * cutoff_hz / fs_hz)      # pre-warped analog cutoff (times 1/(2 fs))
    sos = []
    for k in range(order // 2):
        # analog pole pair at angle theta: s^2 + 2 sin(theta) s + 1, theta = pi(2k+1)/(2N)
        a1 = 2 * np.sin(np.pi * (2 * k + 1) / (2 * order))
        a0 = 1 + a1 * K + K * K
        sos.append([K * K / a0, 2 * K * K / a0, K * K / a0, 1.0,
                    2 * (K * K - 1) / a0, (1 - a1 * K + K * K) / a0])
    if order % 2:
        sos.append([K / (1 + K), K / (1 + K), 0.0, 1.0, (K - 1) / (K + 1), 0.0])
    return np.asarray(sos, np.float64)


def _sosfilt(sos, x):
    """Transposed direct form II, sections in series. sos (S, 6) or (S, 6, N) with N the
    channels (flattened trailing axes of x); x (T, N). Steady-state initial conditions for
    the first sample (unit DC gain sections)."""
    y = x.copy()
    T = x.shape[0]
    for s in range(sos.shape[0]):
        b0, b1, b2, _, a1, a2 = (sos[s, i] for i in range(6))
        x0 = y[0]
        z1 = (1 - b0) * x0
        z2 = (b2 - a2) * x0
        out = np.empty_like(y)
        for t in range(T):
            xt = y[t]
            yt = b0 * xt + z1
            z1 = b1 * xt - a1 * yt + z2
            z2 = b2 * xt - a2 * yt
            out[t] = yt
        y = out
    return y


def _fast_len(n: int) -> int:
    """The smallest 2^a 3^b 5^c >= n (pocketfft is fastest on those)."""
    best = 1 << int(np.ceil(np.log2(max(n, 1))))
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            m = p35
            while m < n:
                m *= 2
            best = min(best, m)
            p35 *= 3
        p5 *= 5
    return best


def sos_gain2(sos, freqs_hz, fs_hz) -> np.ndarray:
    """|H(e^jw)|^2 of the sections at the given frequencies: the forward-backward filter's
    (real, non-negative, zero-phase) frequency response."""
    z1 = np.exp(-2j * np.pi * np.asarray(freqs_hz, np.float64) / fs_hz)
    h = np.ones_like(z1)
    for b0, b1, b2, _, a1, a2 in sos:
        h = h * (b0 + b1 * z1 + b2 * z1 * z1) / (1 + a1 * z1 + a2 * z1 * z1)
    return np.abs(h) ** 2


def filtfilt(x, cutoff_hz, fs_hz: float, order: int = 2, pad: "int | None" = None,
             method: str = "fft"):
    """Zero-phase low-pass of x (T, ...) along axis 0.

    cutoff_hz: a number, or an array broadcastable to x.shape[1:] (per-channel cutoffs; a
    cutoff of 0 or >= fs/2 leaves that channel unfiltered). The magnitude response is the
    Butterworth's squared (-6 dB at the cutoff), the phase zero. The ends are padded with
    the odd reflection (2 x[0] - x[k]), which keeps position and velocity continuous."""
    x = np.asarray(x, np.float64)
    T = x.shape[0]
    if T < 2:
        return x.copy()
    shape = x.shape
    X = x.reshape(T, -1)
    N = X.shape[1]
    fc = np.broadcast_to(np.asarray(cutoff_hz, np.float64), shape[1:]).reshape(-1)
    active = (fc > 0) & (fc < fs_hz / 2)
    out = X.copy()
    if not active.any():
        return out.reshape(shape)
    cols = np.flatnonzero(active)
    # coefficients per channel: (S, 6, n_active)
    uniq = {}
    for c in cols:
        uniq.setdefault(float(fc[c]), []).append(c)
    S = (order + 1) // 2
    sos = np.zeros((S, 6, cols.size))
    pos = {c: i for i, c in enumerate(cols)}
    for f, cs in uniq.items():
        s = butterworth_sos(f, fs_hz, order)
        for c in cs:
            sos[:, :, pos[c]] = s
    if pad is None:
        # a few time constants of the lowest cutoff, at least the scipy default
        pad = int(np.ceil(3 * fs_hz / max(fc[cols].min(), 1e-6) / np.pi)) + 3 * (2 * S + 1)
    pad = int(min(max(pad, 0), T - 1))
    Y = X[:, cols]
    if pad > 0:
        head = 2 * Y[0] - Y[pad:0:-1]
        tail = 2 * Y[-1] - Y[-2:-pad - 2:-1]
        Y = np.concatenate([head, Y, tail])
    if method == "iir":
        # the reference: the recursion run forwards, then backwards (a Python loop over the
        # frames; the FFT path below gives the same response at a fraction of the time)
        Y = _sosfilt(sos, Y)
        Y = _sosfilt(sos, Y[::-1])[::-1]
    else:
        # The forward-backward filter's response is |H|^2, real: applied in the frequency
        # domain it is exactly zero phase. The padded signal is made periodic by its own
        # odd reflection plus a linear detrend, so the wrap-around of the circular
        # convolution lands in the padding, which is cut off.
        n = Y.shape[0]
        ramp = np.linspace(0.0, 1.0, n)[:, None]
        trend = Y[0] + (Y[-1] - Y[0]) * ramp
        R = Y - trend
        # room for the kernel's tails (a few time constants of the lowest cutoff) so the
        # circular convolution is a linear one; a 5-smooth length keeps the FFT fast
        tail = int(np.ceil(8 * fs_hz / max(fc[cols].min(), 1e-6))) + 16
        nfft = _fast_len(n + tail)
        # each channel's transform along the last axis of a contiguous (channels, frames)
        # copy: the same numbers as along axis 0, several times faster (numpy < 2's
        # inverse transform along a strided axis especially)
        Rt = np.ascontiguousarray(R.T)
        f = np.fft.rfftfreq(nfft, 1.0 / fs_hz)
        gain = np.empty((cols.size, f.size))
        for fc_, cs in uniq.items():
            gain[[pos[c] for c in cs]] = sos_gain2(butterworth_sos(fc_, fs_hz, order), f,
                                                   fs_hz)[None, :]

        def part(ab):
            # channels a..b: each channel's transform is its own (the same numbers in any
            # split), so a long take's channels run in stretches side by side
            a, b = ab
            F = np.fft.rfft(Rt[a:b], nfft, axis=-1)
            F *= gain[a:b]
            return np.fft.irfft(F, nfft, axis=-1)[:, :n]
        parts = split_parts(cols.size, max(1, FFT_SPLIT // max(nfft, 1)))
        Yt = thread_map(part, parts)
        Y = (Yt[0] if len(Yt) == 1 else np.concatenate(Yt)).T + trend
    if pad > 0:
        Y = Y[pad:-pad]
    out[:, cols] = Y
    return out.reshape(shape)


def one_euro(x, fs_hz: float, min_cutoff: float = 1.0, beta: float = 0.5,
             d_cutoff: float = 1.0):
    """One Euro filter of x (T, ...) along axis 0 (causal: it lags, unlike filtfilt).
    min_cutoff Hz at rest; the cutoff rises by beta per m/s of speed."""
    x = np.asarray(x, np.float64)
    T = x.shape[0]
    if T < 2:
        return x.copy()
    te = 1.0 / fs_hz

    def alpha(fc):
        tau = 1.0 / (2 * np.pi * fc)
        return 1.0 / (1.0 + tau / te)

    y = np.empty_like(x)
    y[0] = x[0]
    dx = np.zeros_like(x[0])
    ad = alpha(d_cutoff)
    for t in range(1, T):
        d = (x[t] - y[t - 1]) * fs_hz
        dx = dx + ad * (d - dx)
        fc = min_cutoff + beta * np.abs(dx)
        a = alpha(fc)
        y[t] = y[t - 1] + a * (x[t] - y[t - 1])
    return y
