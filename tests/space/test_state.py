import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from innon.space import (
    HumanCentricState,
    SpaceError,
    layout,
    state_from_landmarks,
    state_from_world,
    to_episode_world,
)
from innon.space.example import example_tracking
from innon.space.rotations import random_rotations, relative_angle
from innon.space.se3 import make_pose, transform_points

from .strategies import poses, seeds


def random_state(T: int, rng: np.random.Generator) -> HumanCentricState:
    head = make_pose(random_rotations(T, rng), rng.normal(size=(T, 3)))
    wrists = make_pose(random_rotations(2 * T, rng), rng.normal(size=(2 * T, 3)) * 0.4).reshape(T, 2, 4, 4)
    tips = rng.normal(size=(T, 2, 5, 3)) * 0.1
    gripper = np.linalg.norm(tips[:, :, 0] - tips[:, :, 1], axis=-1)
    return HumanCentricState(head, wrists, tips, gripper, np.ones((T, 59), bool))


@settings(max_examples=40, deadline=None)
@given(seed=seeds, T=st.integers(1, 6))
def test_flat_structured_round_trip(seed, T):
    s = random_state(T, np.random.default_rng(seed))
    vec, mask = s.to_flat()
    assert vec.shape == (T, 59) and mask.all()
    s2 = HumanCentricState.from_flat(vec, mask)
    for name in ("head", "wrists", "fingertips", "gripper"):
        np.testing.assert_allclose(getattr(s2, name), getattr(s, name), atol=1e-12)
    vec2, _ = s2.to_flat()
    np.testing.assert_allclose(vec2, vec, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=seeds)
def test_flat_vector_round_trip_through_matrices(seed):
    rng = np.random.default_rng(seed)
    vec, mask = random_state(4, rng).to_flat()
    # an arbitrary (non-orthonormal) 6D input decodes to a rotation whose encoding is stable
    noisy = vec.copy()
    noisy[:, layout.HEAD_ROTATION] += rng.normal(size=(4, 6)) * 0.1
    once, _ = HumanCentricState.from_flat(noisy, mask).to_flat()
    twice, _ = HumanCentricState.from_flat(once, mask).to_flat()
    np.testing.assert_allclose(twice, once, atol=1e-12)


def world_scene(seed: int):
    tr = example_tracking(num_frames=12, seed=seed)
    return tr.head, tr.landmarks


@settings(max_examples=25, deadline=None)
@given(seed=seeds, G=poses(1, scale=5.0))
def test_relative_slots_invariant_under_any_world_change(seed, G):
    head, lm = world_scene(seed % 1000)
    G = G[0]
    base, _ = state_from_landmarks(head, lm).to_flat()
    moved, _ = state_from_landmarks(
        G @ head, transform_points(G, lm.reshape(-1, 3)[None])[0].reshape(lm.shape)
    ).to_flat()
    rel = slice(layout.WRIST["left"].start, layout.DIM)
    np.testing.assert_allclose(moved[:, rel], base[:, rel], atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(seed=seeds, yaw=st.floats(-np.pi, np.pi), shift=st.lists(st.floats(-3, 3), min_size=3, max_size=3))
def test_yaw_and_shift_of_the_scene_leave_the_episode_unchanged(seed, yaw, shift):
    from innon.space.rotations import yaw_rotation

    head, lm = world_scene(seed % 1000)
    G = make_pose(yaw_rotation(yaw), np.array(shift))
    _, h0, l0, _ = to_episode_world(head, lm)
    _, h1, l1, _ = to_episode_world(G @ head, lm @ G[:3, :3].T + G[:3, 3])
    a, _ = state_from_landmarks(h0, l0).to_flat()
    b, _ = state_from_landmarks(h1, l1).to_flat()
    np.testing.assert_allclose(b, a, atol=1e-9)
    # and the episode starts at the origin, facing +x, z up
    np.testing.assert_allclose(h0[0, :3, 3], 0, atol=1e-12)
    fwd = h0[0, :3, 0]
    assert abs(fwd[1]) < 1e-9 and fwd[0] > 0


def test_numpy_torch_parity_and_gradients():
    head, lm = world_scene(3)
    s_np = state_from_landmarks(head, lm)
    vec_np, mask_np = s_np.to_flat()
    lm_t = torch.tensor(lm, dtype=torch.float64, requires_grad=True)
    s_t = state_from_landmarks(torch.tensor(head), lm_t)
    vec_t, mask_t = s_t.to_flat()
    np.testing.assert_allclose(vec_t.detach().numpy(), vec_np, atol=1e-6)
    assert (mask_t.numpy() == mask_np).all()
    vec_t[:, layout.FINGERTIPS["left"]].sum().backward()
    assert lm_t.grad is not None and torch.isfinite(lm_t.grad).all() and lm_t.grad.abs().sum() > 0
    # decode path: gradient from world fingertips back to the flat vector
    v = torch.tensor(vec_np, requires_grad=True)
    dec = HumanCentricState.from_flat(v, torch.tensor(mask_np))
    dec.fingertips_in_world().sum().backward()
    assert torch.isfinite(v.grad).all() and v.grad[:, layout.WRIST_ROTATION["right"]].abs().sum() > 0
    np.testing.assert_allclose(
        dec.fingertips_in_world().detach().numpy(),
        HumanCentricState.from_flat(vec_np, mask_np).fingertips_in_world(),
        atol=1e-6,
    )


def test_float32_torch_agrees_with_numpy_to_1e6():
    s = random_state(8, np.random.default_rng(1))
    vec, mask = s.to_flat()
    dec_np = HumanCentricState.from_flat(vec, mask)
    dec_t = HumanCentricState.from_flat(torch.tensor(vec, dtype=torch.float32), torch.tensor(mask))
    np.testing.assert_allclose(dec_t.wrists.numpy(), dec_np.wrists, atol=1e-6)


def test_nan_and_missing_hand_mark_slots_invalid_without_leaking():
    head, lm = world_scene(5)
    lm = lm.copy()
    lm[2:4, 1] = np.nan  # right hand missing in frames 2-3
    lm[6, 0, 5] = np.nan  # left index tip lost in frame 6
    valid = np.ones(lm.shape[:3], bool)
    valid[8, 0, 4] = False  # low confidence left thumb tip in frame 8
    s = state_from_landmarks(head, lm, landmark_valid=valid)
    vec, mask = s.to_flat()
    assert np.isfinite(vec).all()
    R = layout.side_indices("right")
    assert not mask[2:4][:, R].any() and mask[0][R].all()
    assert not mask[6, layout.fingertip_slice("left", "index")].any()
    assert not mask[6, layout.GRIPPER["left"]] and mask[6, layout.fingertip_slice("left", "thumb")].all()
    assert not mask[8, layout.fingertip_slice("left", "thumb")].any() and not mask[8, layout.GRIPPER["left"]]
    # everything else in those frames is valid and equals the clean computation
    clean, _ = state_from_landmarks(head, world_scene(5)[1]).to_flat()
    np.testing.assert_allclose(vec[mask], clean[mask], atol=1e-12)
    assert (vec[~mask] == 0).all()


def test_missing_head_invalidates_relative_wrists():
    head, lm = world_scene(2)
    head = head.copy()
    head[4] = np.nan
    vec, mask = state_from_landmarks(head, lm).to_flat()
    assert not mask[4, : layout.WRIST["right"].stop].any()
    assert mask[4, layout.FINGERTIPS["left"]].all()  # tips are relative to the wrist only
    assert np.isfinite(vec).all()


def test_errors_name_the_field():
    s = random_state(3, np.random.default_rng(0))
    with pytest.raises(SpaceError, match="'wrists'.*shape"):
        HumanCentricState(s.head, s.wrists[:, :1], s.fingertips, s.gripper, s.mask).to_flat()
    bad = s.wrists.copy()
    bad[1, 0, :3, :3] *= 1.5
    with pytest.raises(SpaceError, match="'left_wrist'.*not a proper rotation"):
        HumanCentricState(s.head, bad, s.fingertips, s.gripper, s.mask).to_flat()
    tips = s.fingertips.copy()
    tips[0, 1, 2, 0] = np.nan
    with pytest.raises(SpaceError, match="'fingertips'.*non-finite"):
        HumanCentricState(s.head, s.wrists, tips, s.gripper, s.mask).to_flat()
    vec, mask = s.to_flat()
    vec[1, 20] = np.nan
    with pytest.raises(SpaceError, match="'right_wrist_position'"):
        HumanCentricState.from_flat(vec, mask)
    mask[1, 18:27] = False  # masked NaN is fine
    out = HumanCentricState.from_flat(vec, mask)
    assert np.isfinite(out.wrists).all()
    with pytest.raises(SpaceError, match="'state'"):
        HumanCentricState.from_flat(vec[:, :58], mask[:, :58])


def test_state_from_world_matches_landmark_frames():
    tr = example_tracking(num_frames=10, seed=7)
    a, _ = state_from_world(tr.head, tr.wrists, tr.landmarks[:, :, 4:]).to_flat()
    b, _ = state_from_landmarks(tr.head, tr.landmarks).to_flat()
    np.testing.assert_allclose(a, b, atol=1e-9)


def test_gripper_distance_from_tips():
    s = state_from_landmarks(*world_scene(1))
    d = np.linalg.norm(s.fingertips[:, :, 0] - s.fingertips[:, :, 1], axis=-1)
    np.testing.assert_allclose(s.gripper, d, atol=1e-12)
    assert relative_angle(s.head[:, :3, :3], s.head[:, :3, :3]).max() < 1e-12
