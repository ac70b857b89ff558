"""The URDF geometry's rotations (numpy) against scipy's Rotation as the independent truth."""

import numpy as np
from scipy.spatial.transform import Rotation

from ballbot_sim.dynamics import ModelParams, wheel_directions
from ballbot_sim.robot_model import fixed_frames, quaternion_rpy, shortest_arc_quaternion


def test_shortest_arc_takes_z_onto_each_axle_with_scipys_rotation():
    z = np.array([0.0, 0.0, 1.0])
    for _, _, m_i in wheel_directions(ModelParams()):
        quat = shortest_arc_quaternion(z, np.asarray(m_i, float))
        expected, _ = Rotation.align_vectors([m_i], [z])
        assert np.allclose(Rotation.from_quat(quat).apply(z), m_i, atol=1e-12)
        assert np.allclose(Rotation.from_quat(quat).as_matrix(), expected.as_matrix(),
                           atol=1e-12)


def test_rpy_matches_scipys_extrinsic_xyz_angles():
    rng = np.random.default_rng(7)
    for quat in Rotation.random(200, random_state=rng).as_quat():
        assert np.allclose(quaternion_rpy(quat), Rotation.from_quat(quat).as_euler("xyz"),
                           atol=1e-9)


def test_fixed_frames_are_unit_quaternions():
    for _, _, quat in fixed_frames(ModelParams()):
        assert abs(np.linalg.norm(quat) - 1.0) < 1e-12
