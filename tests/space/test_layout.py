import json

from innon.cli import main
from innon.space import layout


def test_slots_are_contiguous_and_cover_59():
    assert layout.DIM == 59
    pos = 0
    for s in layout.SLOTS:
        assert s.start == pos and s.stop > s.start
        pos = s.stop
    assert pos == 59


def test_named_groups_match_design():
    assert (layout.HEAD.start, layout.HEAD.stop) == (0, 9)
    assert (layout.WRIST["left"].start, layout.WRIST["right"].start) == (9, 18)
    assert (layout.FINGERTIPS["left"].start, layout.FINGERTIPS["right"].stop) == (27, 57)
    assert (layout.GRIPPER["left"], layout.GRIPPER["right"]) == (57, 58)
    assert layout.fingertip_slice("right", "little") == slice(54, 57)
    assert len(layout.side_indices("left")) == 9 + 15 + 1


def test_describe_cli_json(capsys):
    assert main(["space", "describe", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["dim"] == 59
    assert [r["name"] for r in data["slots"]][0] == "head_position"
    assert data["slots"][-1] == {
        "name": "right_gripper",
        "start": 58,
        "stop": 59,
        "frame": "-",
        "unit": "m",
        "description": "right thumb-index tip distance",
    }


def test_describe_cli_table(capsys):
    assert main(["space", "describe"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:5] == ["name", "start", "stop", "frame", "unit"]
    assert len(out) == 2 + len(layout.SLOTS)
