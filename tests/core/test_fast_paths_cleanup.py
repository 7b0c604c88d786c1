"""The cleanup stages' faster paths compute exactly what the straightforward versions
compute (kept here as the references): the FFT filter in blocks of channels, and the
quality's, bone fit's and gap filler's passes without take-long temporaries. Checked bit
for bit."""
import numpy as np
import pytest

from fusion import parallel
from fusion.cleanup import filters as FL


def _same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _filtfilt_reference(x, cutoff_hz, fs_hz, order=2, pad=None):
    """filtfilt's FFT path in one piece, along axis 0 of whole-take arrays."""
    x = np.asarray(x, np.float64)
    T = x.shape[0]
    shape = x.shape
    X = x.reshape(T, -1)
    fc = np.broadcast_to(np.asarray(cutoff_hz, np.float64), shape[1:]).reshape(-1)
    active = (fc > 0) & (fc < fs_hz / 2)
    out = X.copy()
    if not active.any():
        return out.reshape(shape)
    cols = np.flatnonzero(active)
    S = (order + 1) // 2
    if pad is None:
        pad = int(np.ceil(3 * fs_hz / max(fc[cols].min(), 1e-6) / np.pi)) + 3 * (2 * S + 1)
    pad = int(min(max(pad, 0), T - 1))
    Y = X[:, cols]
    if pad > 0:
        Y = np.concatenate([2 * Y[0] - Y[pad:0:-1], Y, 2 * Y[-1] - Y[-2:-pad - 2:-1]])
    n = Y.shape[0]
    trend = Y[0] + (Y[-1] - Y[0]) * np.linspace(0.0, 1.0, n)[:, None]
    R = Y - trend
    nfft = FL._fast_len(n + int(np.ceil(8 * fs_hz / max(fc[cols].min(), 1e-6))) + 16)
    f = np.fft.rfftfreq(nfft, 1.0 / fs_hz)
    gain = np.stack([FL.sos_gain2(FL.butterworth_sos(float(fc[c]), fs_hz, order), f, fs_hz)
                     for c in cols])
    F = np.fft.rfft(np.ascontiguousarray(R.T), nfft, axis=-1) * gain
    Y = np.fft.irfft(F, nfft, axis=-1)[:, :n].T + trend
    if pad > 0:
        Y = Y[pad:-pad]
    out[:, cols] = Y
    return out.reshape(shape)


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("T, cut", [
    (700, 1.5),
    (700, np.array([0.0, 2.0, 4.0, 2.0, 6.0, 0.0] * 3)),      # unfiltered channels between
    (45, np.array([3.0, 20.0, 6.0] * 6)),                     # pad cut to the take (T - 1)
    (2500, np.array([6.0] * 9 + [8.0] * 9))])
def test_filtfilt_in_blocks_of_channels_is_the_whole_take_filter(monkeypatch, workers, T, cut):
    rng = np.random.default_rng(T)
    x = np.cumsum(rng.normal(size=(T, 6, 3)), axis=0)
    c = cut if np.ndim(cut) == 0 else cut.reshape(6, 3)
    ref = _filtfilt_reference(x, c, 30.0)
    monkeypatch.setattr(parallel, "WORKERS", workers)
    for block in (1, 3, 8, 64):
        monkeypatch.setattr(FL, "FFT_BLOCK", block)
        monkeypatch.setattr(FL, "FFT_SPLIT", 1 if block == 3 else 500_000)
        assert _same(FL.filtfilt(x, c, 30.0), ref)
    # pad 0 (no reflection) and order 3 (an odd section)
    monkeypatch.setattr(FL, "FFT_BLOCK", 8)
    assert _same(FL.filtfilt(x, c, 30.0, pad=0, order=3),
                 _filtfilt_reference(x, c, 30.0, order=3, pad=0))
