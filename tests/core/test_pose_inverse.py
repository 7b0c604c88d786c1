"""rigid.pose_inverse: the closed-form inverse of rigid poses (no LAPACK call), and the
general inverse for anything else."""
import numpy as np

from fusion.rigid import pose_inverse


def _random_pose(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = R, rng.normal(scale=3.0, size=3)
    return m


def test_rigid_poses_match_the_general_inverse():
    rng = np.random.default_rng(4)
    for _ in range(500):
        m = _random_pose(rng)
        inv = pose_inverse(m)
        assert np.abs(inv - np.linalg.inv(m)).max() < 1e-12
        assert np.abs(inv @ m - np.eye(4)).max() < 1e-12
        assert (inv[3] == [0, 0, 0, 1]).all()


def test_not_rigid_gets_the_general_inverse():
    rng = np.random.default_rng(5)
    m = _random_pose(rng)
    scaled = m.copy()
    scaled[:3, :3] *= 1.01                      # a similarity, not a rigid pose
    assert np.allclose(pose_inverse(scaled) @ scaled, np.eye(4), atol=1e-12)
    projective = m.copy()
    projective[3, 0] = 0.1
    assert np.allclose(pose_inverse(projective) @ projective, np.eye(4), atol=1e-12)
    nan = m.copy()
    nan[0, 3] = np.nan
    assert np.isnan(pose_inverse(nan)).any()
    # other shapes are the general inverse's (3x3 here)
    a = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    assert np.allclose(pose_inverse(a), np.linalg.inv(a))
