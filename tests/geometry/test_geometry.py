import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tactar.geometry import (
    R_ROBOT_FROM_XR,
    Transform,
    matrix_to_quat,
    quat_angle,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    quat_slerp,
    quat_to_matrix,
    quat_to_rotvec,
    robot_pose_to_xr,
    rotation_6d,
    rotation_from_6d,
    wxyz_to_xyzw,
    xr_pose_to_robot,
    xyzw_to_wxyz,
)

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
quats = (
    st.tuples(finite, finite, finite, finite)
    .filter(lambda q: np.linalg.norm(q) > 0.1)
    .map(lambda q: quat_normalize(np.array(q)))
)
vec3 = st.tuples(*(st.floats(-5, 5, allow_nan=False),) * 3).map(np.array)


@given(quats)
def test_matrix_round_trip(q):
    R = quat_to_matrix(q)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.isclose(np.linalg.det(R), 1.0)
    back = matrix_to_quat(R)
    assert back[0] >= 0.0
    # q and -q are the same rotation; with w == 0 both are canonical
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-8


@given(quats, quats)
def test_product_matches_matrix_product(a, b):
    assert np.allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b))


@given(quats, vec3, quats, vec3, vec3)
@settings(max_examples=50)
def test_transform_composition_and_inverse(qa, pa, qb, pb, x):
    A = Transform(pa, qa)
    B = Transform(pb, qb)
    assert np.allclose((A @ B).apply(x), A.apply(B.apply(x)))
    assert np.allclose((A @ A.inverse()).as_matrix(), np.eye(4), atol=1e-9)
    assert np.allclose(Transform.from_matrix(A.as_matrix()).as_matrix(), A.as_matrix())


@given(vec3.filter(lambda v: np.linalg.norm(v) < 3.1))
def test_rotvec_round_trip(v):
    assert np.allclose(quat_to_rotvec(quat_from_rotvec(v)), v, atol=1e-8)


@given(quats)
def test_xyzw_boundary_round_trip(q):
    xyzw = wxyz_to_xyzw(q)
    assert xyzw[3] == q[0] and np.array_equal(xyzw[:3], q[1:])
    assert np.array_equal(xyzw_to_wxyz(xyzw), q)


@given(quats)
def test_rotation_6d_round_trip(q):
    R = quat_to_matrix(q)
    assert rotation_6d(R).shape == (6,)
    assert np.allclose(rotation_from_6d(rotation_6d(R)), R, atol=1e-9)


def test_slerp_endpoints_and_midpoint():
    a = np.array([1.0, 0, 0, 0])
    b = quat_from_axis_angle([0, 0, 1], np.pi / 2)
    assert np.allclose(quat_slerp(a, b, 0.0), a)
    assert np.allclose(quat_slerp(a, b, 1.0), b)
    assert np.isclose(quat_angle(a, quat_slerp(a, b, 0.5)), np.pi / 4)


def test_xr_axes_map_to_robot_axes():
    # forward in WebXR (-z) is +x in the robot world; up (+y) is +z; right (+x) is -y
    assert np.allclose(R_ROBOT_FROM_XR @ [0, 0, -1], [1, 0, 0])
    assert np.allclose(R_ROBOT_FROM_XR @ [0, 1, 0], [0, 0, 1])
    assert np.allclose(R_ROBOT_FROM_XR @ [1, 0, 0], [0, -1, 0])
    assert np.isclose(np.linalg.det(R_ROBOT_FROM_XR), 1.0)


def test_xr_yaw_is_robot_yaw():
    # turning left in XR (+angle about +y_xr) is turning left about +z in the robot frame
    q_xr = wxyz_to_xyzw(quat_from_axis_angle([0, 1, 0], 0.3))
    T = xr_pose_to_robot([0.1, 1.2, -0.4], q_xr)
    assert np.allclose(T.position, [0.4, -0.1, 1.2])
    assert np.allclose(T.quat_wxyz, quat_from_axis_angle([0, 0, 1], 0.3))


@given(vec3, quats)
def test_xr_robot_round_trip(p, q):
    q_xyzw = wxyz_to_xyzw(q)
    p_back, q_back = robot_pose_to_xr(xr_pose_to_robot(p, q_xyzw))
    assert np.allclose(p_back, p)
    assert np.isclose(quat_angle(xyzw_to_wxyz(q_back), q), 0.0, atol=1e-6)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="4 components"):
        quat_to_matrix([1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="zero or non-finite"):
        quat_normalize([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        Transform([np.nan, 0, 0])
