"""The synthetic actor the clock tests share (a helper module, not a test module): a
non-periodic moving body seen by sensors with random poses, timestamps and noise."""
import numpy as np

from fusion.joints import get_joint_set

JS = get_joint_set("kinect_v1")


def actor_motion(duration_s, seed=0):
    """A non-periodic synthetic actor: a rest pose whose joints follow smooth random paths
    (sums of sinusoids at incommensurate frequencies), the body drifting and turning.
    Returns f(t_s) -> (n, J, 3) world positions."""
    rng = np.random.default_rng(seed)
    J = len(JS)
    rest = rng.normal(0, 0.25, (J, 3)) + np.array([0, 1.0, 0])
    freqs = rng.uniform(0.2, 1.7, (J, 3, 4))
    phases = rng.uniform(0, 2 * np.pi, (J, 3, 4))
    amps = rng.uniform(0.02, 0.12, (J, 3, 4))

    def f(t):
        t = np.asarray(t, float)[:, None, None, None]
        local = rest + (amps * np.sin(2 * np.pi * freqs * t + phases)).sum(-1)
        yaw = 0.6 * np.sin(0.13 * t[:, 0, 0, 0]) + 0.4 * t[:, 0, 0, 0] / duration_s
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.zeros((len(yaw), 3, 3))
        R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1, -s, c
        root = np.stack([0.3 * np.sin(0.21 * t[:, 0, 0, 0]), 0 * yaw,
                         0.3 * np.cos(0.17 * t[:, 0, 0, 0])], -1)
        return np.einsum("nij,nkj->nki", R, local) + root[:, None]
    return f


def random_pose(seed):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    return q, rng.normal(0, 2.0, 3)


def sensor_view(f, times_true_s, stamps_us, seed, noise=0.005, mirror=False):
    """(positions in that sensor's space (F, J, 3), its timestamps)."""
    R, t = random_pose(seed)
    P = f(times_true_s) @ R.T + t
    P = P + np.random.default_rng(seed + 100).normal(0, noise, P.shape)
    if mirror:
        P = P[:, list(JS.mirror)]
    return P, np.asarray(stamps_us, np.float64)


def drifting_pair(duration_s, seed, frames, fps=30.0):
    """Two sensors of one actor over ``frames`` frames: a at ``fps`` on the true clock, b
    really running at 29.97 fps, starting 0.2 s later, its timestamps 0.5 s late and
    1000 ppm slow. Returns (Pa, sa, Pb, sb, tb_true) with tb_true b's true frame times (s)."""
    f = actor_motion(duration_s, seed=seed)
    ta = np.arange(frames) / fps
    tb_true = np.arange(frames) / 29.97 + 0.2
    stamps_b = 1e6 + 0.5e6 + (tb_true * (1 - 1e-3)) * 1e6
    Pa, sa = sensor_view(f, ta, 1e6 + ta * 1e6, 1)
    Pb, sb = sensor_view(f, tb_true, stamps_b, 2)
    return Pa, sa, Pb, sb, tb_true
