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
    if not active.any():
        return X.copy().reshape(shape)
    cols = np.flatnonzero(active)
    # coefficients per channel: (S, 6, n_active)
    uniq = {}
    for c in cols:
        uniq.setdefault(float(fc[c]), []).append(c)
    S = (order + 1) // 2
    if pad is None:
        # a few time constants of the lowest cutoff, at least the scipy default
        pad = int(np.ceil(3 * fs_hz / max(fc[cols].min(), 1e-6) / np.pi)) + 3 * (2 * S + 1)
    pad = int(min(max(pad, 0), T - 1))
    if method == "iir":
        sos = np.zeros((S, 6, cols.size))
        pos = {c: i for i, c in enumerate(cols)}
        for f, cs in uniq.items():
            s = butterworth_sos(f, fs_hz, order)
            for c in cs:
                sos[:, :, pos[c]] = s
        Y = X[:, cols]
        if pad > 0:
            head = 2 * Y[0] - Y[pad:0:-1]
            tail = 2 * Y[-1] - Y[-2:-pad - 2:-1]
            Y = np.concatenate([head, Y, tail])
        # the reference: the recursion run forwards, then backwards (a Python loop over the
        # frames; the FFT path below gives the same response at a fraction of the time)
        Y = _sosfilt(sos, Y)
        Y = _sosfilt(sos, Y[::-1])[::-1]
        if pad > 0:
            Y = Y[pad:-pad]
        out = X.copy()
        out[:, cols] = Y
        return out.reshape(shape)
    return _fft_filtfilt(X, cols, uniq, fs_hz, order, pad,
                         float(fc[cols].min())).reshape(shape)


# channels per block of the FFT filter: each block's padding, detrend, transforms and
# output pass through buffers a few channels wide, which stay in cache and are reused by
# the allocator (whole-take temporaries cost about as much as the transforms themselves)
FFT_BLOCK = 8


def _fft_filtfilt(X, cols, uniq, fs_hz, order, pad, fc_min):
    """filtfilt's FFT path: X (T, N) float64, cols the filtered channels (ascending), uniq
    {cutoff: [channels]}, pad the reflected frames at each end, fc_min the lowest cutoff.

    The forward-backward filter's response is |H|^2, real: applied in the frequency domain
    it is exactly zero phase. The padded signal is made periodic by its own odd reflection
    plus a linear detrend, so the wrap-around of the circular convolution lands in the
    padding, which is cut off. Each channel's numbers are its own (its transform along a
    contiguous row), so any grouping of channels into blocks and stretches gives the same
    bits."""
    T, N = X.shape
    n = T + 2 * pad
    # room for the kernel's tails (a few time constants of the lowest cutoff) so the
    # circular convolution is a linear one; a 5-smooth length keeps the FFT fast
    nfft = _fast_len(n + int(np.ceil(8 * fs_hz / max(fc_min, 1e-6))) + 16)
    f = np.fft.rfftfreq(nfft, 1.0 / fs_hz)
    gains = np.empty((len(uniq), f.size))
    which = np.empty(N, np.intp)
    for i, (fc_, cs) in enumerate(uniq.items()):
        gains[i] = sos_gain2(butterworth_sos(fc_, fs_hz, order), f, fs_hz)
        which[cs] = i
    ramp = np.linspace(0.0, 1.0, n)
    out = np.empty_like(X)
    if cols.size < N:
        rest = np.setdiff1d(np.arange(N), cols)
        out[:, rest] = X[:, rest]

    def block(a, b):
        c = cols[a:b]
        sel = slice(int(c[0]), int(c[-1]) + 1) if c[-1] - c[0] == b - a - 1 else c
        # (channels, frames): the odd reflections 2 x[0] - x[k] at both ends
        # nfft wide, zeros after the signal: the transform's own zero padding, without
        # its copy
        full = np.empty((b - a, nfft))
        full[:, n:] = 0.0
        buf = full[:, :n]
        mid = buf[:, pad:pad + T]
        mid[...] = X[:, sel].T
        if pad > 0:
            buf[:, :pad] = 2 * mid[:, :1] - mid[:, pad:0:-1]
            buf[:, pad + T:] = 2 * mid[:, -1:] - mid[:, -2:-pad - 2:-1]
        y0 = buf[:, :1].copy()
        trend = y0 + (buf[:, -1:] - y0) * ramp
        buf -= trend
        F = np.fft.rfft(full, axis=-1)
        F *= gains[0] if len(gains) == 1 else gains[which[c]]
        y = np.fft.irfft(F, nfft, axis=-1)[:, pad:pad + T]
        y += trend[:, pad:pad + T]
        out[:, sel] = y.T

    def part(ab):
        for a in range(ab[0], ab[1], FFT_BLOCK):
            block(a, min(a + FFT_BLOCK, ab[1]))
    # a long take's channels in stretches side by side
    thread_map(part, split_parts(cols.size, max(1, FFT_SPLIT // max(nfft, 1))))
    return out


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
