import os
import threading
from functools import partial
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
import yaml

from innon.robots import AssetNotFoundError, RobotConfigError, list_robots, load_config, load_robot
from innon.robots.config import CONFIG_DIR, PACKAGE_ASSETS, Description, config_from_dict


def _yaml(name="innon_humanoid") -> dict:
    return yaml.safe_load((CONFIG_DIR / f"{name}.yaml").read_text())


def _write(tmp_path: Path, d: dict, name="robot.yaml") -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(d))
    return p


def test_builtin_configs_load_as_frozen_dataclasses():
    names = list_robots()
    assert {"g1_inspire", "h1_inspire", "gr1t1_fourier", "innon_humanoid", "innon_humanoid_gripper"} <= set(
        names
    )
    for n in names:
        c = load_config(n)
        assert c.name == n
        assert set(c.hands) == {"left", "right"}
        assert all(len(c.groups[g]) > 0 for g in ("left_arm", "right_arm", "left_hand", "right_hand"))
        with pytest.raises(AttributeError):
            c.name = "x"  # frozen
    g = load_config("innon_humanoid_gripper")
    assert g.is_gripper == {"left": True, "right": True}
    assert g.hands["left"].fingertips is None


def test_official_configs_name_their_source():
    for n in ("g1_inspire", "h1_inspire", "gr1t1_fourier"):
        d = load_config(n).description
        assert (
            not d.builtin and d.repository.startswith("https://github.com/") and d.url.startswith("https://")
        )


def test_missing_link_names_the_config_and_field(tmp_path):
    d = _yaml()
    d["hands"]["left"]["fingertips"]["index"] = "no_such_link"
    p = _write(tmp_path, d)
    with pytest.raises(RobotConfigError) as e:
        load_robot(p)
    msg = str(e.value)
    assert str(p) in msg and "hands.left.fingertips.index.link" in msg and "no_such_link" in msg


def test_missing_joint_and_bad_fields(tmp_path):
    d = _yaml()
    d["groups"]["right_arm"][2] = "ghost_joint"
    with pytest.raises(RobotConfigError, match=r"groups\.right_arm.*ghost_joint"):
        load_robot(_write(tmp_path, d))
    d = _yaml()
    del d["head"]
    with pytest.raises(RobotConfigError, match=r"field 'head'.*missing"):
        load_robot(_write(tmp_path, d))
    d = _yaml()
    d["colour"] = "blue"
    with pytest.raises(RobotConfigError, match=r"field '<root>': unknown key 'colour'"):
        load_robot(_write(tmp_path, d))
    d = _yaml()
    d["limits"] = {"left_elbow_joint": [1.0, 0.5]}
    with pytest.raises(RobotConfigError, match=r"limits\.left_elbow_joint"):
        load_robot(_write(tmp_path, d))
    with pytest.raises(RobotConfigError, match="no built-in robot"):
        load_robot("robot_that_does_not_exist")


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d["hands"]["left"].update(wrist_lnk="x"),
            "field 'hands.left': unknown key 'wrist_lnk' (did you mean 'wrist_link'?)",
        ),
        (
            lambda d: d["hands"].update(rigth=d["hands"]["right"]),
            "field 'hands': unknown key 'rigth' (did you mean 'right'?)",
        ),
        (
            lambda d: d["hands"]["left"]["mcp"].pop("middle"),
            "field 'hands.left.mcp.middle': missing (a link name)",
        ),
        (
            lambda d: d["hands"]["left"]["fingertips"].pop("ring"),
            "field 'hands.left.fingertips.ring': missing",
        ),
        (
            lambda d: d["hands"]["left"]["scale"].update(thumbb=1.0),
            "field 'hands.left.scale': unknown fingers ['thumbb']",
        ),
        (
            lambda d: d["hands"]["left"].pop("fingertips"),
            "field 'hands.left.fingertips': give exactly one of",
        ),
        (lambda d: d["groups"].update(left_arm="a"), "field 'groups.left_arm': expected a list, got 'a'"),
        (lambda d: d.update(velocity={"j": "fast"}), "field 'velocity.j': expected float, got 'fast'"),
        (
            lambda d: d.update(hand_objective="ik"),
            "field 'hand_objective': expected one of ('vector', 'dexpilot'), got 'ik'",
        ),
        (lambda d: d.update(mimic=[{"joint": "a"}]), "field 'mimic[0].source': missing"),
        (
            lambda d: d.update(joint_vectors={"v": ["a", {"joint": "b", "scael": 2}]}),
            "field 'joint_vectors.v[1]': unknown key 'scael' (did you mean 'scale'?)",
        ),
        (lambda d: d.update(source="x"), "field '<root>': unknown key 'source'"),
    ],
)
def test_config_errors_name_the_file_and_field(edit, message):
    d = _yaml()
    edit(d)
    with pytest.raises(RobotConfigError) as e:
        config_from_dict(d, "x.yaml")
    assert str(e.value).startswith(f"x.yaml: {message}"), str(e.value)


def test_yaml_shorthands_read_as_their_full_form():
    short = _yaml()
    full = _yaml()
    for side in ("left", "right"):
        tips = short["hands"][side]["fingertips"]
        assert all(isinstance(t, str) for t in tips.values())  # the shipped config uses bare link names
        full["hands"][side]["fingertips"] = {f: {"link": t, "offset": [0, 0, 0]} for f, t in tips.items()}
        del short["hands"][side]["scale"]["thumb"]  # omitted fingers scale 1
        full["hands"][side]["scale"]["thumb"] = 1.0
    short["mimic"] = None  # an empty YAML entry is its default
    short["joint_vectors"] = {"v": ["left_elbow_joint"]}
    full["joint_vectors"] = {"v": [{"joint": "left_elbow_joint", "scale": 1.0, "offset": 0.0}]}
    a, b = config_from_dict(short, "x.yaml"), config_from_dict(full, "x.yaml")
    assert a == b and a.hands["left"].fingertips["index"].offset == (0.0, 0.0, 0.0)
    assert list(a.hands["left"].scale) == ["thumb", "index", "middle", "ring", "little"]
    # a bare description path
    assert config_from_dict({**full, "description": "d.urdf"}, "x.yaml").description == Description("d.urdf")


def test_landmark_that_moves_with_the_fingers_is_rejected(tmp_path):
    d = _yaml()
    d["hands"]["right"]["mcp"]["middle"] = "right_middle_distal"  # hangs below a finger joint
    with pytest.raises(RobotConfigError, match=r"hands\.right\.mcp\.middle"):
        load_robot(_write(tmp_path, d))


def test_tightened_limits_and_mimic_ranges(tmp_path):
    d = _yaml()
    d["limits"] = {"left_elbow_joint": [0.2, 1.5]}
    r = load_robot(_write(tmp_path, d))
    k = r.joint_names.index("left_elbow_joint")
    assert (r.lower[k], r.upper[k]) == (0.2, 1.5)
    # a mimic joint never leaves its own range: the source's range shrinks instead
    for j, s, m, o in zip(r.mimic_joint, r.mimic_source, r.mimic_mult, r.mimic_off):
        lo, hi = sorted((m * r.lower[s] + o, m * r.upper[s] + o))
        assert lo >= r.lower[j] - 1e-12 and hi <= r.upper[j] + 1e-12


def test_g1_thumb_mimic_tightens_its_source(robots_dir):
    r = load_robot("g1_inspire", assets=robots_dir)
    k = r.joint_names.index("R_thumb_proximal_pitch_joint")
    # URDF: pitch in [-0.1, 0.6], intermediate = 1.6 pitch in [0, 0.8], distal = 2.4 pitch in [0, 1.2]
    assert np.isclose(r.lower[k], 0.0) and np.isclose(r.upper[k], 0.5)
    assert len(r.mimic) == 12


def test_asset_search_order_and_error(tmp_path, robots_dir, monkeypatch):
    monkeypatch.setenv("INNON_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("INNON_ROBOT_ASSETS", str(tmp_path / "a") + os.pathsep + str(robots_dir))
    r = load_robot("h1_inspire", allow_download=False)
    assert r.description_path == robots_dir / "h1_inspire_hat/urdf/h1_inspire.urdf"
    monkeypatch.setenv("INNON_ROBOT_ASSETS", "")
    with pytest.raises(AssetNotFoundError) as e:
        load_robot("h1_inspire", assets=tmp_path / "nowhere", allow_download=False)
    msg = str(e.value)
    assert (
        str(tmp_path / "nowhere") in msg and str(tmp_path / "cache") in msg and "RogerQi/human-policy" in msg
    )


def test_download_into_the_cache_from_a_local_server(tmp_path, monkeypatch):
    # a real HTTP server on 127.0.0.1 stands in for the official repository
    root = PACKAGE_ASSETS / "innon_humanoid"
    server = ThreadingHTTPServer(("127.0.0.1", 0), partial(SimpleHTTPRequestHandler, directory=str(root)))
    th = threading.Thread(target=server.serve_forever, daemon=True)
    th.start()
    try:
        d = _yaml()
        d["name"] = "downloaded"
        d["description"] = {
            "path": "remote/innon_humanoid.urdf",
            "url": f"http://127.0.0.1:{server.server_port}/innon_humanoid.urdf",
        }
        monkeypatch.setenv("INNON_CACHE", str(tmp_path / "cache"))
        monkeypatch.setenv("INNON_ROBOT_ASSETS", "")
        yaml_path = _write(tmp_path, d)
        # loading never downloads by itself (a server's startup, a conversion, a test): it says how
        with pytest.raises(AssetNotFoundError, match="innon robots download downloaded"):
            load_robot(yaml_path, assets=tmp_path / "empty")
        assert not (tmp_path / "cache").exists()
        # the one explicit command fetches it into the cache; then loading finds it there
        from innon.cli import main

        assert main(["robots", "download", str(yaml_path)]) == 0
        r = load_robot(yaml_path, assets=tmp_path / "empty")
        assert r.description_path == tmp_path / "cache/robots/remote/innon_humanoid.urdf"
        assert r.description_path.read_bytes() == (root / "innon_humanoid.urdf").read_bytes()
    finally:
        server.shutdown()


def test_joint_vector_helpers(robots_dir):
    h1 = load_robot("h1_inspire", assets=robots_dir)
    rng = np.random.default_rng(0)
    x = rng.random((4, 26))
    q = h1.vector_to_q("ph2d", x)
    assert q.shape == (4, h1.nq)
    np.testing.assert_allclose(h1.q_to_vector("ph2d", q), x, atol=1e-12)
    k = h1.joint_names.index("L_index_proximal_joint")
    np.testing.assert_allclose(q[:, k], 1.7 * (1 - x[:, 7]))  # 1 = open = 0 rad
    # mimic joints follow
    km = h1.joint_names.index("L_index_intermediate_joint")
    np.testing.assert_allclose(q[:, km], q[:, k])
    gr1 = load_robot("gr1t1_fourier", assets=robots_dir)
    robot = rng.uniform(-0.2, 0.2, (3, 32))
    q = gr1.vector_to_q("actionnet_robot", robot)
    q = gr1.vector_to_q("actionnet_hand", rng.uniform(-0.5, 0, (3, 12)), q_base=q)
    np.testing.assert_allclose(gr1.q_to_vector("actionnet_robot", q), robot, atol=1e-12)
    assert gr1.joint_names[int(gr1.joint_index(["head_pitch_joint"])[0])] == "head_pitch_joint"
    with pytest.raises(ValueError, match="26 entries"):
        h1.vector_to_q("ph2d", x[:, :20])
