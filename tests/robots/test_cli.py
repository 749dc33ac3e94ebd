import yaml

from innon.cli import main
from innon.robots.config import CONFIG_DIR


def test_robots_list(capsys):
    assert main(["robots", "list"]) == 0
    out = capsys.readouterr().out
    for n in ("g1_inspire", "h1_inspire", "gr1t1_fourier", "innon_humanoid", "innon_humanoid_gripper"):
        assert n in out
    assert "unitreerobotics/unitree_ros" in out


def test_robots_check_builtin_and_official(capsys, robots_dir):
    assert main(["robots", "check", "innon_humanoid"]) == 0
    out = capsys.readouterr().out
    assert (
        "left_arm (7)" in out
        and "right_hand (11)" in out
        and "mimic 1.05 x right_index_proximal_joint" in out
    )
    assert out.strip().endswith("ok")
    assert main(["robots", "check", "gr1t1_fourier", "--assets", str(robots_dir)]) == 0
    out = capsys.readouterr().out
    assert "held at the nominal posture: 18 joints" in out  # legs, waist and head


def test_robots_check_reports_a_missing_link(tmp_path, capsys):
    d = yaml.safe_load((CONFIG_DIR / "innon_humanoid.yaml").read_text())
    d["head"]["link"] = "eye_that_is_not_there"
    p = tmp_path / "broken.yaml"
    p.write_text(yaml.safe_dump(d))
    assert main(["robots", "check", str(p)]) == 1
    err = capsys.readouterr().err
    assert str(p) in err and "head.link" in err and "eye_that_is_not_there" in err


def test_robots_check_missing_description(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("INNON_ROBOT_ASSETS", "")
    monkeypatch.setenv("INNON_CACHE", str(tmp_path / "cache"))
    d = yaml.safe_load((CONFIG_DIR / "h1_inspire.yaml").read_text())
    d["description"]["url"] = ""  # no download attempt in tests
    p = tmp_path / "h1.yaml"
    p.write_text(yaml.safe_dump(d))
    assert main(["robots", "check", str(p), "--assets", str(tmp_path / "none")]) == 1
    err = capsys.readouterr().err
    assert "not found" in err and str(tmp_path / "none") in err and "INNON_ROBOT_ASSETS" in err
