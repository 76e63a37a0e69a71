import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from kinematics.transforms import (
    inv_T,
    kabsch,
    pose_to_T,
    rot_to_wxyz,
    rot_xyz,
    rotation_angle,
    wxyz_to_rot,
    wxyz_to_xyzw,
    xyz_from_rot,
    xyzw_to_wxyz,
)

angles = arrays(np.float64, (3,), elements=st.floats(-1.5, 1.5))


@settings(max_examples=60, deadline=None)
@given(angles)
def test_euler_round_trip(a):
    r = rot_xyz(a)
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.allclose(xyz_from_rot(r), a, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(angles)
def test_quaternion_round_trips(a):
    r = rot_xyz(a)
    q = rot_to_wxyz(r)
    assert not np.any(np.isnan(q))
    assert np.isclose(np.linalg.norm(q), 1.0)
    assert np.allclose(wxyz_to_rot(q), r, atol=1e-10)
    assert np.allclose(xyzw_to_wxyz(wxyz_to_xyzw(q)), q)


def test_quaternion_order_matches_pinocchio():
    import pinocchio as pin
    r = rot_xyz(np.array([0.3, -0.7, 1.1]))
    q_pin = pin.Quaternion(r).coeffs()  # xyzw
    assert np.allclose(np.abs(wxyz_to_xyzw(rot_to_wxyz(r))), np.abs(q_pin))


def test_inverse_and_kabsch():
    rng = np.random.default_rng(3)
    T = pose_to_T(rng.normal(size=3), rng.normal(size=3) * 0.5)
    assert np.allclose(T @ inv_T(T), np.eye(4))
    pb = rng.normal(size=(20, 3))
    pa = pb @ T[:3, :3].T + T[:3, 3]
    assert np.allclose(kabsch(pa, pb), T, atol=1e-10)
    assert rotation_angle(T[:3, :3] @ T[:3, :3].T) < 1e-7
