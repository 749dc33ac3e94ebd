from __future__ import annotations

import numpy as np
import pytest

from innon.evaluation.env import TaskEnv, object_distance
from innon.evaluation.planner import PlannerConfig, plan
from innon.evaluation.tasks import get_task
from innon.space import HumanCentricState, state_from_landmarks


@pytest.fixture(scope="module")
def robot():
    from innon.robots import load_robot

    return load_robot("innon_humanoid")


def test_robot_demos_succeed_open_loop_in_the_task_env(robot):
    """Planner demos through the robot's exact inverse, replayed open loop with physics (no
    rendering): the named object is reached first in >= 95 % of 20 seeds and lifted in >= 90 %."""
    task = get_task("language")
    ok, lifted, fails = 0, 0, []
    for seed in range(20):
        inst = task.sample(seed, "id")
        p = plan(inst, robot)
        res = robot.retarget(p.state, p.mask, source="robot")
        assert res.reached.mean() > 0.95, (seed, "plan out of the robot's reach")
        q = res.q
        with TaskEnv(robot, inst, q0=q[0]) as env:
            for t in range(1, len(q)):
                env.send_joint_targets(q[t])
                env.step()
            s = env.success()
        ok += s["reach"]
        lifted += s["lift"]
        if not s["reach"]:
            fails.append((seed, env.outcome()))
    assert ok >= 19, fails
    # the scripted grasp lifts the named object (>= 90 %; the shallow grasp before lifted 7/20)
    assert lifted >= 18, lifted


def test_human_plans_are_consistent_and_reach_the_target():
    task = get_task("language")
    for seed, split in ((0, "id"), (1, "ood"), (2, "id")):
        inst = task.sample(seed, split)
        p = plan(inst, "human")
        n = p.num_frames
        assert p.state.shape == (n, 59) and p.mask.all() and p.landmarks_W.shape == (n, 2, 9, 3)
        # the state is the landmarks' (as the converters compute it) and matches the planned wrists
        vec, _ = state_from_landmarks(p.head_W, p.landmarks_W).to_flat()
        assert np.allclose(vec, p.state)
        st = HumanCentricState.from_flat(p.state, p.mask)
        wr_W = np.linalg.inv(p.T_A_W)[None, None] @ p.wrists_A
        assert np.allclose(st.head[:, None] @ st.wrists, wr_W, atol=1e-6)
        assert np.allclose(p.head_W[0, :3, 3], 0.0) and abs(p.head_W[0, 1, 0]) < 1e-9  # episode world
        # the head holds the robot's pose by default: 50 deg down at the table, not moving
        pitch = np.rad2deg(np.arcsin(-p.head_A[:, 2, 0]))
        assert np.allclose(pitch, 50.0) and np.allclose(p.head_A, p.head_A[0])
        # fingertips (in A) come within 3 cm of the named object, never of another one first
        lm_A = p.landmarks_W @ p.T_A_W[:3, :3].T + p.T_A_W[:3, 3]
        d = []
        for o in inst.objects:
            c = np.array(
                [0.45 + o.xy[0], o.xy[1], -inst.scene.table_below_head + o.table_object().half_height()]
            )
            pts = lm_A[:, :, 4:].reshape(-1, 3)
            d.append(object_distance(pts, c, np.eye(3), o.primitive, o.size).reshape(n, -1).min(-1))
        d = np.stack(d, -1)  # (n, K)
        first = np.argmax((d < 0.03).any(-1))
        assert (d[first] < 0.03)[inst.target] and np.argmin(d[first]) == inst.target


def test_head_motion_is_an_option():
    inst = get_task("language").sample(0, "id")
    p = plan(inst, "human", cfg=PlannerConfig(head_motion=True))
    pitch = np.rad2deg(np.arcsin(-p.head_A[:, 2, 0]))
    assert 44 < pitch.min() and pitch.max() < 56 and pitch.std() > 0.1
    sway = np.linalg.norm(p.head_A[:, :3, 3] - p.head_A[0, :3, 3], axis=-1)
    assert 1e-3 < sway.max() < 0.03
    # the state is still the landmarks' in the episode world of the moving head
    vec, _ = state_from_landmarks(p.head_W, p.landmarks_W).to_flat()
    assert np.allclose(vec, p.state)


def test_plans_reproduce_from_seeds_and_vary_between_them(robot):
    inst = get_task("language").sample(4, "id")
    a, b = plan(inst, "human", 11), plan(inst, "human", 11)
    assert np.array_equal(a.state, b.state) and np.array_equal(a.landmarks_W, b.landmarks_W)
    c = plan(inst, "human", 12)
    assert a.state.shape != c.state.shape or not np.allclose(a.state, c.state)
    r1, r2 = plan(inst, robot), plan(inst, robot)
    assert np.array_equal(r1.state, r2.state) and r1.embodiment == robot.name
    with pytest.raises(ValueError, match="embodiment"):
        plan(inst, "dog")


def test_pick_place_demos_open_loop(robot):
    """Pick-and-place demos replayed open loop: in the robot's reach, the object grasped in >= 90 %
    of 20 seeds; placing is measured (docs/EVALUATION.md), the floor here only guards it."""
    task = get_task("pick_place")
    grasp = place = 0
    for seed in range(20):
        inst = task.sample(seed, "id")
        p = plan(inst, robot)
        assert p.events["retract"] > p.events["release"] > p.events["lower"] > p.events["carry"]
        res = robot.retarget(p.state, p.mask, source="robot")
        assert res.reached.mean() > 0.95, (seed, "plan out of the robot's reach")
        with TaskEnv(robot, inst, q0=res.q[0]) as env:
            for t in range(1, len(res.q)):
                env.send_joint_targets(res.q[t])
                env.step()
            s = env.success()
        grasp += s["grasp"]
        place += s["place"]
    assert grasp >= 18 and place >= 5, (grasp, place)


def test_bimanual_plans_take_the_vessel_then_the_receiver(robot):
    """Human plans: the right hand's fingertips reach the vessel, later the left hand's reach
    the receiver, then the hands meet. Robot demos replayed open loop (seeds 0-5): the grasp
    stages are measured (docs/EVALUATION.md: both 20/20 latched, tilt 0/20); the floor guards them."""
    task = get_task("bimanual")
    for seed, split in ((0, "id"), (1, "ood")):
        inst = task.sample(seed, split)
        p = plan(inst, "human")
        ev = p.events
        assert ev["right_close"] < ev["left_reach"] < ev["left_close"] < ev["bring"] < ev["tilt"]
        lm_A = p.landmarks_W @ p.T_A_W[:3, :3].T + p.T_A_W[:3, 3]
        for k, side, t in ((inst.target, 1, ev["right_lift"]), (inst.receiver, 0, ev["left_lift"])):
            o = inst.objects[k]
            c = np.array(
                [0.45 + o.xy[0], o.xy[1], -inst.scene.table_below_head + o.table_object().half_height()]
            )
            d = object_distance(lm_A[t, side, 4:], c, np.eye(3), o.primitive, o.size)
            assert d.min() < 0.03, (seed, side, d)
        wr = p.wrists_A[:, :, :3, 3]
        assert np.linalg.norm(wr[ev["tilt"], 0] - wr[ev["tilt"], 1]) < 0.2  # the hands met
    stages = {s: 0 for s in task.stages}
    for seed in range(6):
        inst = task.sample(seed, "id")
        p = plan(inst, robot)
        res = robot.retarget(p.state, p.mask, source="robot")
        # the grasps are in reach; the tilt's last part is beyond the wrist's roll limit
        assert res.reached[: p.events["tilt"]].mean() > 0.95, seed
        with TaskEnv(robot, inst, q0=res.q[0]) as env:
            for t in range(1, len(res.q)):
                env.send_joint_targets(res.q[t])
                env.step()
            for s, ok in env.success().items():
                stages[s] += ok
    assert stages["right_grasp"] >= 5 and stages["left_grasp"] >= 5, stages
