from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from innon.evaluation.env import TaskEnv, home_q, object_distance
from innon.evaluation.planner import plan
from innon.evaluation.tasks import get_task


@pytest.fixture(scope="module")
def robot():
    from innon.robots import load_robot

    return load_robot("innon_humanoid")


def _replay(env: TaskEnv, q: np.ndarray) -> None:
    env.reset(q[0])
    for t in range(1, len(q)):
        env.send_joint_targets(q[t])
        env.step()


def test_object_distance_per_primitive():
    p = np.array([[0.1, 0, 0], [0, 0, 0], [0, 0, 0.2]])
    R = np.eye(3)
    assert np.allclose(object_distance(p, np.zeros(3), R, "sphere", (0.05,)), [0.05, -0.05, 0.15])
    assert np.allclose(object_distance(p, np.zeros(3), R, "box", (0.05, 0.05, 0.05)), [0.05, -0.05, 0.15])
    assert np.allclose(object_distance(p, np.zeros(3), R, "cylinder", (0.05, 0.1)), [0.05, -0.05, 0.1])
    assert np.allclose(
        object_distance(p, np.zeros(3), R, "ellipsoid", (0.05, 0.05, 0.1)), [0.05, -0.05, 0.05]
    )
    with pytest.raises(ValueError, match="primitive"):
        object_distance(p, np.zeros(3), R, "torus", (0.1,))


def test_reach_success_on_the_named_object_and_failure_on_another(robot):
    inst = get_task("language").sample(3, "id")
    with TaskEnv(robot, inst) as env:
        assert env.success() == {"reach": False, "lift": False}
        # objects rest on the table and stay there while nothing touches them
        z0 = env.object_positions()[:, 2]
        assert np.allclose(env.rest_heights, z0)
        for _ in range(30):
            env.step()
        assert np.allclose(env.object_positions()[:, 2], z0, atol=2e-3)
        assert env.success() == {"reach": False, "lift": False} and env.outcome()["first_reached"] is None

        p = plan(inst, robot)
        _replay(env, robot.inverse(p.state, p.mask, source="robot"))
        assert env.success()["reach"], env.outcome()
        assert env.outcome()["first_reached"] == inst.target_object.name

        # a demonstration for another object: that one is reached first, which fails the trial
        other = (inst.target + 1) % len(inst.objects)
        p = plan(replace(inst, target=other), robot)
        _replay(env, robot.inverse(p.state, p.mask, source="robot"))
        out = env.outcome()
        assert out["first_reached"] == inst.objects[other].name
        assert env.success() == {"reach": False, "lift": False}
        assert out["min_distance_m"][inst.objects[other].name] < env.env_cfg.reach_tol


def test_lift_needs_the_object_held_up_by_a_hand(robot):
    inst = get_task("language").sample(3, "id")
    with TaskEnv(robot, inst) as env:
        p = plan(inst, robot)
        q = robot.inverse(p.state, p.mask, source="robot")
        _replay(env, q[: p.events["lift"]])  # reached, not lifted yet
        assert env.success()["reach"] and not env.success()["lift"]
        k = inst.target
        # flung: high above its rest place, far from every hand -> not a lift
        env.place_object(k, env.object_positions()[k] + [0.3, 0.0, 0.3])
        env.step()
        assert not env.success()["lift"] and env.outcome()["target_max_rise_m"] > 0.25
        # held: raised into the hand -> a lift
        tip = env.hand_points()[np.argmax(env.hand_points()[:, 2])]
        env.place_object(k, tip)
        assert tip[2] - env.rest_heights[k] > env.env_cfg.lift_height + 0.01
        env.step()
        assert env.success() == {"reach": True, "lift": True}, env.outcome()
        env.reset()
        assert env.success() == {"reach": False, "lift": False}
        assert np.allclose(env.read_joint_positions(), home_q(robot), atol=1e-2)
    # the start posture follows the planner's rest (cached per config, not per robot alone)
    from dataclasses import replace

    from innon.evaluation.planner import DEFAULT_PLANNER

    curled = home_q(robot, replace(DEFAULT_PLANNER, curl_rest=0.6))
    assert np.abs(curled - home_q(robot)).max() > 0.05
    assert np.array_equal(home_q(robot), home_q(robot, DEFAULT_PLANNER))


def test_human_and_robot_views_of_the_same_table_match(robot):
    """Same head pose, same instance: the table and objects look the same in the human render
    and the robot's head camera (same lights, camera, table), away from the arms."""
    from innon.sim.tabletop import build_human_scene, render_human

    inst = get_task("language").sample(2, "id")
    with TaskEnv(robot, inst) as env:
        img_r = env.get_images()["head"].astype(float)
        H = env.head_pose()
    h = float(H[2, 3])
    T_R_W = np.eye(4)
    T_R_W[2, 3] = h
    head_W = np.linalg.inv(T_R_W) @ H
    img_h = render_human(
        build_human_scene(inst.tabletop(), head_height=h), head_W[None], np.full((1, 2, 9, 3), np.nan), T_R_W
    )[0].astype(float)
    band = (slice(60, 110), slice(120, 200))  # the far middle of the table: no arm there at rest
    assert np.abs(img_r[band] - img_h[band]).mean() < 4.0
    assert img_h[band].mean() > 100  # lit by the scene's lights, not the headlight alone


def test_pick_place_success_needs_grasp_then_a_released_object_resting_in_the_box(robot):
    inst = get_task("pick_place").sample(0, "id")
    k, box = inst.target, inst.container
    with TaskEnv(robot, inst) as env:
        assert env.success() == {"grasp": False, "place": False}
        box_p = env.object_positions()[box]
        inside = box_p + [0.0, 0.0, 0.03]  # above the box floor, inside its walls
        # dropped into the box without a grasp first: no success
        env.place_object(k, inside)
        for _ in range(20):
            env.step()
        assert env.success() == {"grasp": False, "place": False}
        assert np.linalg.norm(env.object_positions()[k][:2] - box_p[:2]) < 0.02  # it rests in the box
        # grasped: raised into a hand
        env.reset()
        tip = env.hand_points()[np.argmax(env.hand_points()[:, 2])]
        env.place_object(k, tip)
        env.step()
        assert env.success() == {"grasp": True, "place": False}, env.outcome()
        # released beside the box on the table: not placed
        beside = env.object_positions()[box] + [0.0, 0.17, 0.0]
        env.place_object(k, beside)
        for _ in range(15):
            env.step()
        assert env.success() == {"grasp": True, "place": False}
        # released into the box, coming to rest there, no hand near: placed (latched)
        env.place_object(k, inside)
        for _ in range(15):
            env.step()
        assert env.success() == {"grasp": True, "place": True}, env.outcome()
        env.place_object(k, beside)
        env.step()
        assert env.success()["place"]
        # the box itself did not move
        assert np.allclose(env.object_positions()[box], box_p, atol=2e-3)


def _quat_about_x(deg: float) -> np.ndarray:
    a = np.deg2rad(deg) / 2
    return np.array([np.cos(a), np.sin(a), 0.0, 0.0])


def test_bimanual_stages_are_judged_by_physics_and_latch_in_order(robot):
    from innon.evaluation.env import TaskEnvConfig

    inst = get_task("bimanual").sample(0, "id")
    vessel, receiver = inst.target, inst.receiver
    # over_tol 1 m: the hands at rest are 0.4 m apart, "over" is tested below
    with TaskEnv(robot, inst, TaskEnvConfig(over_tol=1.0)) as env:
        stages = ("right_grasp", "left_grasp", "tilt")
        assert env.success() == dict.fromkeys(stages, False)
        pts, side = env.hand_points(), env._hand_side
        right_top = pts[side == 1][np.argmax(pts[side == 1, 2])]
        left_low = pts[side == 0][np.argmin(pts[side == 0, 2])]
        assert right_top[2] > left_low[2] and right_top[2] - env.rest_heights[vessel] > 0.05
        # the receiver held up by the left hand alone: not a stage (the right grasp comes first)
        env.place_object(receiver, left_low)
        env.step()
        assert env.success() == dict.fromkeys(stages, False), env.outcome()
        # the vessel tipped on its side on the table, far from the hands: no grasp, no tilt
        env.place_object(vessel, env.object_positions()[vessel] + [0.0, -0.1, 0.0], _quat_about_x(90))
        env.step()
        assert not env.success()["right_grasp"]
        # upright in the right hand: both grasps (the left still holds the receiver), no tilt yet
        env.place_object(receiver, left_low)
        env.place_object(vessel, right_top, _quat_about_x(0))
        env.step()
        assert env.success() == {"right_grasp": True, "left_grasp": True, "tilt": False}, env.outcome()
        # tilted 45 deg: not enough; 80 deg, still held above the receiver: tilt (resting on the
        # hand's top, not inside it, so that one physics step does not push it round)
        on_top = right_top + [0.0, 0.0, 0.035]
        env.place_object(receiver, left_low)
        env.place_object(vessel, on_top, _quat_about_x(45))
        env.step()
        assert not env.success()["tilt"]
        env.place_object(receiver, left_low)
        env.place_object(vessel, on_top, _quat_about_x(80))
        env.step()
        assert env.success() == dict.fromkeys(stages, True), env.outcome()
        assert env.outcome()["vessel_max_tilt_deg"] > env.env_cfg.tilt_deg
        # latched: dropping both afterwards changes nothing
        for _ in range(10):
            env.step()
        assert env.success() == dict.fromkeys(stages, True)
    # the same tilt with the hands 0.4 m apart (default over_tol 0.1 m): not over the receiver
    with TaskEnv(robot, inst) as env:
        env.place_object(receiver, left_low)
        env.place_object(vessel, right_top, _quat_about_x(0))
        env.step()
        env.place_object(receiver, left_low)
        env.place_object(vessel, right_top + [0.0, 0.0, 0.035], _quat_about_x(80))
        env.step()
        assert env.success() == {"right_grasp": True, "left_grasp": True, "tilt": False}, env.outcome()


def test_task_env_friction_is_elliptic_and_checked(robot):
    import mujoco

    from innon.evaluation.env import TaskEnvConfig
    from innon.sim.interface import MujocoRobot, MujocoRobotConfig

    inst = get_task("language").sample(0, "id")
    with TaskEnv(robot, inst) as env:
        assert env.model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and env.model.opt.impratio == 10.0
    # the plain simulator (the serve one) grasps with the same contact model
    with MujocoRobot(robot) as sim:
        assert sim.model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC and sim.model.opt.impratio == 10.0
    soft = MujocoRobotConfig(friction_cone="pyramidal", impratio=1.0)
    with TaskEnv(robot, inst, TaskEnvConfig(sim=soft)) as env:
        assert env.model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL and env.model.opt.impratio == 1.0
    with pytest.raises(ValueError, match="friction_cone"):
        TaskEnv(robot, inst, TaskEnvConfig(sim=MujocoRobotConfig(friction_cone="round")))
