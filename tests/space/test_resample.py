import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from innon.space import (
    SpaceError,
    nearest_indices,
    resample_mask,
    resample_poses,
    resample_vectors,
    uniform_times,
)
from innon.space.rotations import random_rotations, relative_angle, so3_exp
from innon.space.se3 import make_pose


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 20), rate=st.sampled_from([24.0, 30.0, 60.0, 90.0]))
def test_resampling_hits_endpoints_exactly(seed, n, rate):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.005, 0.05, size=n))
    poses = make_pose(random_rotations(n * 2, rng), rng.normal(size=(n * 2, 3))).reshape(n, 2, 4, 4)
    new_t = np.concatenate([[t[0]], np.sort(rng.uniform(t[0], t[-1], size=7)), [t[-1]]])
    out = resample_poses(t, poses, new_t)
    assert out.shape == (9, 2, 4, 4)
    assert (out[0] == poses[0]).all() and (out[-1] == poses[-1]).all()
    R = out[..., :3, :3]
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    grid = uniform_times(t[0], t[-1], rate)
    assert np.allclose(np.diff(grid), 1 / rate) if len(grid) > 1 else True


def test_slerp_midpoint_is_geodesic_half():
    axis = np.array([0.0, 0.0, 1.0])
    R0, R1 = np.eye(3), so3_exp(axis * 2.0)
    poses = np.stack([make_pose(R0, np.zeros(3)), make_pose(R1, np.array([1.0, 2.0, 3.0]))])
    mid = resample_poses(np.array([0.0, 1.0]), poses, np.array([0.5]))[0]
    np.testing.assert_allclose(relative_angle(R0, mid[:3, :3]), 1.0, atol=1e-12)
    np.testing.assert_allclose(mid[:3, :3], so3_exp(axis * 1.0), atol=1e-12)
    np.testing.assert_allclose(mid[:3, 3], [0.5, 1.0, 1.5])
    # near pi still geodesic
    R2 = so3_exp(np.array([1.0, 0, 0]) * 3.1)
    q = resample_poses(
        np.array([0.0, 1.0]), np.stack([np.eye(4), make_pose(R2, np.zeros(3))]), np.array([0.5])
    )
    np.testing.assert_allclose(relative_angle(np.eye(3), q[0, :3, :3]), 1.55, atol=1e-9)


def test_vectors_and_masks():
    t = np.array([0.0, 0.1, 0.2])
    x = np.array([[0.0, 1.0], [1.0, 3.0], [2.0, 5.0]])
    np.testing.assert_allclose(resample_vectors(t, x, np.array([0.05, 0.2])), [[0.5, 2.0], [2.0, 5.0]])
    m = np.array([True, False, True])
    np.testing.assert_array_equal(
        resample_mask(t, m, np.array([0.0, 0.05, 0.1, 0.2])), [True, False, False, True]
    )


def test_bad_timestamps_raise():
    with pytest.raises(SpaceError, match="increase strictly"):
        resample_vectors(np.array([0.0, 0.2, 0.1]), np.zeros((3, 2)), np.array([0.1]), field="timestamp")
    with pytest.raises(SpaceError, match="outside"):
        resample_vectors(np.array([0.0, 0.1]), np.zeros((2, 2)), np.array([0.5]))


def test_nearest_indices_with_tolerance():
    idx, ok = nearest_indices(np.array([0.0, 0.1, 0.2, 0.9]), np.array([0.04, 0.16, 0.5]), tolerance=0.2)
    np.testing.assert_array_equal(idx, [0, 2, 2])
    np.testing.assert_array_equal(ok, [True, True, False])
