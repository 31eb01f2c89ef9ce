"""The impactor pose input: the angular velocity edem_node takes from two successive poses."""

import numpy as np

from destruction_sim.core.edem import kernels as K
from destruction_sim.nodes.edem_node import pose_angular_velocity


def test_angular_velocity_from_successive_poses_inverts_the_rotation_update():
    rng = np.random.default_rng(4)
    for _ in range(200):
        q0 = rng.normal(size=4)
        q0 /= np.linalg.norm(q0)
        w = rng.normal(0, 5.0, 3)
        dt = 10 ** rng.uniform(-4, -1)
        q1 = np.array(K._qintegrate(*q0, *w, dt))
        got = pose_angular_velocity(q0, q1 if rng.random() < 0.5 else -q1, dt)  # -q1: the same pose
        assert np.allclose(got, w, rtol=1e-6, atol=1e-6 * np.linalg.norm(w))


def test_no_rotation_or_no_time_gives_zero_spin():
    q = np.array([0.1, -0.2, 0.3, 0.9])
    q /= np.linalg.norm(q)
    assert not pose_angular_velocity(q, q, 0.01).any()
    assert not pose_angular_velocity(q, -q, 0.01).any()
    assert not pose_angular_velocity([0, 0, 0, 1.0], q, 0.0).any()
    # a half turn about z in 1 s: pi rad/s
    assert np.allclose(pose_angular_velocity([0, 0, 0, 1.0], [0, 0, 1.0, 0.0], 1.0), [0, 0, np.pi])
