from __future__ import annotations

import shutil
import warnings

import mujoco
import numpy as np
import pytest

from innon.sim import (
    DescriptionError,
    MissingMeshWarning,
    SceneConfig,
    build_scene,
    load_description,
    robot_source,
)

NAMES = ("g1_inspire", "h1_inspire", "gr1t1_fourier")


@pytest.mark.parametrize("name", NAMES)
def test_official_robot_compiles_with_meshes_and_joint_map(official, name):
    path = official(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MissingMeshWarning)  # every official mesh is present
        scene = build_scene([robot_source(path, name=name)], SceneConfig(offscreen=(64, 48)))
    m = scene.model
    r = scene.robots[name]
    assert m.nmesh > 10 and len(r.qpos_adr) >= 51
    assert len(set(r.qpos_adr.tolist())) == len(r.qpos_adr)
    # fixed base: no free joint, the robot's joints are all of the model's dofs
    assert m.nq == len(r.qpos_adr)
    # playing q in the robot's joint order lands on the named joints
    q = np.clip(np.linspace(-0.2, 0.2, len(r.qpos_adr)), r.lower, r.upper)
    scene.pose({name: q})
    k = len(q) // 2
    jn = r.source.joint_names[k]
    assert scene.data.qpos[m.joint(f"{name}/{jn}").qposadr[0]] == pytest.approx(q[k])
    # standing on the floor at the nominal posture
    scene.pose({name: np.clip(np.zeros(len(q)), r.lower, r.upper)})
    from innon.sim.scene import _subtree_geoms, geom_extent

    ext = geom_extent(m, scene.data, _subtree_geoms(m, r.root_body))
    assert ext[0, 2] == pytest.approx(0.0, abs=1e-6)


def test_three_robots_side_by_side_spaced_along_y(official):
    srcs = [robot_source(official(n), name=n) for n in NAMES]
    scene = build_scene(srcs, SceneConfig(offscreen=(64, 48)))
    ys = [scene.data.xpos[r.root_body][1] for r in scene.robots.values()]
    assert np.all(np.diff(ys) > 0.4), ys  # in the given order, left to right from the camera
    for name, r in scene.robots.items():
        assert scene.model.joint(r.joint_ids[0]).name.startswith(f"{name}/")


def test_missing_meshes_are_skipped_with_a_warning(robots_dir, tmp_path):
    # a copy of the small Inspire hand URDF without its mesh folder: every mesh is missing
    src = robots_dir / "inspire_hand" / "inspire_hand_left.urdf"
    if not src.is_file():
        pytest.skip(f"{src} not found")
    dst = tmp_path / "hand.urdf"
    shutil.copy(src, dst)
    with pytest.warns(MissingMeshWarning, match="missing meshes"):
        spec = load_description(dst)
    m = spec.compile()
    assert m.nmesh == 0 and m.njnt == 12  # the kinematics survive, only the shapes are gone
    with pytest.warns(MissingMeshWarning):
        scene = build_scene([robot_source(dst, name="hand")], SceneConfig(offscreen=(64, 48)))
    assert len(scene.robots["hand"].qpos_adr) == 12


def test_partly_missing_meshes_keep_the_others(robots_dir, tmp_path):
    stl = next((robots_dir / "unitree_g1" / "meshes").glob("*.STL"), None)
    if stl is None:
        pytest.skip("no G1 mesh found")
    urdf = f"""<robot name="two">
      <link name="base"><visual><geometry><mesh filename="{stl}"/></geometry></visual></link>
      <link name="arm">
        <visual><geometry><mesh filename="meshes/gone.STL"/></geometry></visual>
        <visual><geometry><box size="0.1 0.1 0.3"/></geometry></visual>
      </link>
      <joint name="j" type="revolute"><parent link="base"/><child link="arm"/>
        <axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
    </robot>"""
    p = tmp_path / "two.urdf"
    p.write_text(urdf)
    with pytest.warns(MissingMeshWarning, match="gone.STL"):
        m = load_description(p).compile()
    types = set(m.geom_type.tolist())
    assert m.nmesh == 1 and int(mujoco.mjtGeom.mjGEOM_BOX) in types


def test_bad_descriptions_name_the_file(tmp_path):
    with pytest.raises(DescriptionError, match="not found"):
        load_description(tmp_path / "nope.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    with pytest.raises(DescriptionError, match="bad.urdf"):
        load_description(bad)


def test_unknown_joint_names_are_reported(gr1_source):
    from innon.sim import RobotSource

    src = RobotSource("gr1", gr1_source.description_path, ("not_a_joint",))
    with pytest.raises(DescriptionError, match="not_a_joint"):
        build_scene([src], SceneConfig(offscreen=(64, 48)))


@pytest.mark.parametrize("name", ["innon_humanoid", "innon_humanoid_gripper"])
def test_builtin_robots_compile_and_map_their_joints(name):
    robots = pytest.importorskip("innon.robots")
    robot = robots.load_robot(name)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MissingMeshWarning)
        scene = build_scene([robot], SceneConfig(offscreen=(64, 48)))
    r = scene.robots[robot.name]
    assert len(r.qpos_adr) == len(robot.joint_names)
    assert np.allclose(r.lower, robot.lower, atol=1e-9) and np.allclose(r.upper, robot.upper, atol=1e-9)
    assert np.allclose(scene.data.qpos[r.qpos_adr], robot.nominal_q)
