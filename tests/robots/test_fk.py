import numpy as np
import pinocchio as pin
import pytest
import torch

from innon.space import FINGERS, SIDES, layout, rot6d_to_matrix, state_from_world, wrist_frame_from_landmarks


def pinocchio_reference(r, q):
    """The human-centric vector by a per-frame Pinocchio loop, the wrist frame rebuilt from landmarks."""
    m, d = r.model, r.model.createData()
    c = r.config
    fid = m.getFrameId
    T = q.shape[0]
    head, wrists, tips = np.zeros((T, 4, 4)), np.zeros((T, 2, 4, 4)), np.full((T, 2, 5, 3), np.nan)
    for t in range(T):
        pin.forwardKinematics(m, d, q[t])
        pin.updateFramePlacements(m, d)
        base = d.oMf[fid(c.base_link)].homogeneous
        binv = np.linalg.inv(base)
        head[t] = binv @ d.oMf[fid(c.head.link)].homogeneous @ c.head.offset.matrix()
        for i, s in enumerate(SIDES):
            h = c.hands[s]
            p = {k: (binv @ d.oMf[fid(v)].homogeneous)[:3, 3] for k, v in h.mcp.items()}
            w = (binv @ d.oMf[fid(h.wrist_link)].homogeneous)[:3, 3]
            W = wrist_frame_from_landmarks(w, p["index"], p["middle"], p["little"], s) @ h.correction.matrix()
            wrists[t, i] = W
            if h.fingertips is not None:
                for k, f in enumerate(FINGERS):
                    M = binv @ d.oMf[fid(h.fingertips[f].link)].homogeneous
                    tips[t, i, k] = M[:3, :3] @ np.asarray(h.fingertips[f].offset) + M[:3, 3]
    vec, mask = state_from_world(head, wrists, tips).to_flat()
    return vec, mask


def test_fk_matches_pinocchio(any_robot):
    r = any_robot
    q = r.random_q(12, np.random.default_rng(3))
    vec, mask = r.forward(q)
    ref, ref_mask = pinocchio_reference(r, q)
    assert vec.shape == (12, layout.DIM) and mask.dtype == bool
    if r.config.is_gripper["left"]:
        # gripper slots come from the joint through the linear map, not from tips
        assert not mask[:, layout.FINGERTIPS["left"]].any() and mask[:, layout.GRIPPER["left"]].all()
        ref_mask = ref_mask.copy()
        ref_mask[:, [layout.GRIPPER[s] for s in SIDES]] = True
    np.testing.assert_array_equal(mask, ref_mask)
    pos = np.r_[0:3, 9:12, 18:21, 27:57]
    np.testing.assert_allclose(vec[:, pos][mask[:, pos]], ref[:, pos][mask[:, pos]], atol=1e-6, rtol=0)
    for sl in (layout.HEAD_ROTATION, *layout.WRIST_ROTATION.values()):
        Ra, Rb = rot6d_to_matrix(vec[:, sl]), rot6d_to_matrix(ref[:, sl])
        ang = np.arccos(np.clip((np.trace(np.swapaxes(Ra, -1, -2) @ Rb, axis1=-2, axis2=-1) - 1) / 2, -1, 1))
        assert ang.max() < 1e-6


def test_torch_path_agrees_and_is_differentiable(any_robot):
    r = any_robot
    q = r.random_q(6, np.random.default_rng(4))
    vec, _ = r.forward(q)
    qt = torch.tensor(q, requires_grad=True)
    vt, mt = r.forward(qt)
    assert isinstance(vt, torch.Tensor) and mt.dtype == torch.bool
    np.testing.assert_allclose(vt.detach().numpy(), vec, atol=1e-9)
    vt[:, layout.WRIST["right"]].sum().backward()
    g = qt.grad.numpy()
    assert np.isfinite(g).all()
    assert np.abs(g[:, r.groups["right_arm"]]).sum() > 0  # the arm moves the wrist...
    assert np.abs(g[:, r.groups["left_arm"]]).sum() == 0  # ...the other arm does not


def test_torch_gradient_is_the_true_derivative(humanoid):
    r = humanoid
    q0 = torch.tensor(r.random_q(2, np.random.default_rng(5)))
    idx = torch.as_tensor(np.r_[r.groups["left_arm"], r.groups["left_hand"][:4]])

    def f(sub):
        q = q0.clone()
        q[:, idx] = sub
        return r.forward(q)[0][:, np.r_[9:18, 27:42]]

    assert torch.autograd.gradcheck(f, (q0[:, idx].clone().requires_grad_(True),), eps=1e-6, atol=1e-5)


def test_fk_shape_errors_and_episode_world(humanoid):
    r = humanoid
    with pytest.raises(ValueError, match=r"q must be \(T, 36\)"):
        r.forward(np.zeros((3, 5)))
    q = r.random_q(5, np.random.default_rng(0))
    vec, _ = r.forward(q, episode_world=True)
    np.testing.assert_allclose(vec[:, :3], 0, atol=1e-12)  # fixed head: at the origin every frame
    R = rot6d_to_matrix(vec[:, layout.HEAD_ROTATION])
    assert abs(R[0, 1, 0]) < 1e-12  # facing +x: no yaw left
    base_vec, _ = r.forward(q)
    np.testing.assert_allclose(vec[:, 9:], base_vec[:, 9:])  # only the head slots change


def test_canonical_wrist_frame_of_the_builtin_hand(humanoid):
    # fingers along +x, tips curl toward +z (palm normal), little finger on +y for the right hand
    r = humanoid
    q = np.tile(r.nominal_q, (2, 1))
    q[1] = r.upper * np.isin(np.arange(r.nq), r.groups["right_hand"]) + q[1] * ~np.isin(
        np.arange(r.nq), r.groups["right_hand"]
    )
    q = r.apply_mimic(q)
    vec, _ = r.forward(q)
    tips = vec[:, layout.FINGERTIPS["right"]].reshape(2, 5, 3)
    assert (tips[0, 1:, 0] > 0.12).all() and abs(tips[0, 1:, 2]).max() < 0.01  # open: straight ahead
    assert tips[0, 4, 1] > 0 > tips[0, 1, 1]  # little on +y, index on -y (right hand)
    assert (tips[1, 1:, 2] > 0.03).all()  # closed: toward the palm side
    lt = r.forward(r.nominal_q[None])[0][0, layout.FINGERTIPS["left"]].reshape(5, 3)
    assert lt[4, 1] < 0 < lt[1, 1]  # the left hand mirrors
