"""fusion.rigid.norm3: the numbers of np.linalg.norm(v, axis=-1), bit for bit (the
registration's and the cleanup's results must not move when a stage switches to it)."""
import numpy as np
import pytest

from fusion.rigid import norm3


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("shape", [(3,), (7, 3), (4, 50, 20, 3), (2, 0, 3)])
def test_norm3_is_linalg_norm_bit_for_bit(dtype, shape):
    rng = np.random.default_rng(3)
    v = (rng.normal(size=shape) * rng.choice([1e-6, 1.0, 1e3], size=shape)).astype(dtype)
    if v.size > 6:
        v.reshape(-1)[::7] = np.nan
        v.reshape(-1)[1::11] = np.inf
        v.reshape(-1)[2::13] = -0.0
    for keep in (False, True):
        a = np.linalg.norm(v, axis=-1, keepdims=keep)
        b = norm3(v, keepdims=keep)
        assert b.dtype == a.dtype and b.shape == a.shape
        assert np.array_equal(a, b, equal_nan=True)
        assert a.tobytes() == b.tobytes()


def test_norm3_other_shapes_fall_back():
    v = np.arange(8.0).reshape(2, 4)
    assert np.array_equal(norm3(v), np.linalg.norm(v, axis=-1))
    assert np.array_equal(norm3(np.arange(6).reshape(2, 3)),
                          np.linalg.norm(np.arange(6).reshape(2, 3), axis=-1))
