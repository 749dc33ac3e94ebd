from __future__ import annotations

import numpy as np
import pytest

from innon.evaluation.data import episode_specs, execute, generate, human_episode
from innon.evaluation.env import matched_planner
from innon.evaluation.planner import plan
from innon.evaluation.tasks import EVAL_SEED_OFFSET, OOD_WORDS, VALIDATION_SEED_OFFSET, get_task


@pytest.fixture(scope="module")
def robot():
    from innon.robots import load_robot

    return load_robot("innon_humanoid")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, robot):
    root = tmp_path_factory.mktemp("eval_data") / "language"
    summary = generate(root, "language", n_human=2, n_robot=2, robot=robot, progress=False)
    return root, summary


def check_instances(eps: list[dict], task_name: str, n_human: int, n_robot: int) -> None:
    """Each episode (in ``episode_specs`` order) names its instance's instruction and seed."""
    task = get_task(task_name)
    for e, spec in zip(eps, episode_specs(n_human, n_robot), strict=True):
        assert e["tasks"] == [task.sample(spec.seed, spec.split).instruction]
        assert e["original_file"] == f"{task_name}/{spec.split}/seed={spec.seed}"


def test_generated_dataset_loads_with_both_embodiments(dataset):
    from innon.datasets.lerobot import LeRobotDataset

    root, summary = dataset
    assert summary["human"] == 2 and summary["robot"] == 2 and summary["robot_failed"] == 0
    ds = LeRobotDataset(root)
    eps = ds.episodes()
    assert [e["embodiment"] for e in eps] == ["human", "innon_humanoid", "human", "innon_humanoid"]
    check_instances(eps, "language", 2, 2)
    for e in eps:
        fr = ds.frames(e["episode_index"])
        assert fr["observation.state"].shape == (e["length"], 59) and fr["observation.state_mask"].all()
        img = ds.video_frames(e["episode_index"], [0, e["length"] - 1])
        assert img.shape == (2, 240, 320, 3) and img.std() > 10
        # keypoints: the resting hands are in view
        assert np.isfinite(fr["observation.keypoints_2d"][0]).mean() > 0.5
    robot_ep = ds.frames(1)
    # robot logs: state from FK of the measured joints, action from the commands: they differ a little
    s, a = robot_ep["observation.state"], robot_ep["action"]
    assert np.abs(s[1:] - a[:-1]).max() > 1e-4 and np.abs(s[1:, 9:27] - a[:-1, 9:27]).mean() < 0.02
    assert np.allclose(s[:, :9], s[0, :9], atol=1e-5)  # the robot's head is fixed


def test_human_and_robot_heads_have_the_same_pose_distribution(dataset, robot):
    """The normalised head slots (episode world) of human and robot episodes agree (the robot's
    head cannot move, so human heads hold its pose), and so do head heights above the table."""
    from innon.datasets.lerobot import LeRobotDataset
    from innon.evaluation.env import robot_head

    ds = LeRobotDataset(dataset[0])
    heads = {"human": [], "innon_humanoid": []}
    for e in ds.episodes():
        fr = ds.frames(e["episode_index"])
        heads[e["embodiment"]].append(fr["observation.state"][:, :9])
    h, r = (np.concatenate(heads[k]) for k in ("human", "innon_humanoid"))
    assert len(h) > 50 and len(r) > 50
    for q in (0.0, 0.5, 1.0):  # position (m) and rotation (6D) slots, distribution quantiles
        assert np.abs(np.quantile(h, q, axis=0) - np.quantile(r, q, axis=0)).max() < 1e-4
    # rendering: the human head stands as high above the floor as the robot's (table: the same)
    inst = get_task("language").sample(0, "id")
    p = plan(inst, "human", cfg=matched_planner(robot))
    assert abs(p.head_height - robot_head(robot)[1]) < 1e-3


def test_rerun_resumes_and_rewrites_nothing(dataset, robot):
    root, _ = dataset
    again = generate(root, "language", n_human=2, n_robot=2, robot=robot, progress=False)
    assert again["written"] == 0 and again["skipped_existing"] == 4


def test_evaluation_seeds_and_ood_robot_data_are_refused(tmp_path):
    with pytest.raises(ValueError, match="evaluation seeds"):
        generate(tmp_path / "x", "language", 1, 1, seed=EVAL_SEED_OFFSET - 1, progress=False)
    with pytest.raises(ValueError, match="validation seeds"):
        generate(tmp_path / "v", "language", 1, 1, seed=VALIDATION_SEED_OFFSET - 1, progress=False)
    with pytest.raises(ValueError, match="O.O.D."):
        generate(tmp_path / "y", "language", 1, 1, robot_splits=("id", "ood"), progress=False)
    assert not any((tmp_path / d).exists() for d in ("x", "y", "v"))


def test_ood_words_never_occur_in_robot_episodes():
    task = get_task("language")
    specs = episode_specs(300, 300, seed=5)
    robot_words = set()
    human_ood = 0
    for s in specs:
        inst = task.sample(s.seed, s.split)
        words = (
            set(inst.instruction.split()) | {o.colour for o in inst.objects} | {o.shape for o in inst.objects}
        )
        if s.kind == "robot":
            robot_words |= words
        else:
            human_ood += bool(words & OOD_WORDS)
    assert not robot_words & OOD_WORDS
    assert human_ood >= 140  # half the human episodes are O.O.D.


def test_episodes_reproduce_from_their_seeds(robot):
    inst = get_task("language").sample(9, "id")
    a = human_episode(plan(inst, "human"), render=False)
    b = human_episode(plan(inst, "human"), render=False)
    assert np.array_equal(a.state, b.state) and a.task == inst.instruction
    p = plan(inst, robot)
    r1, r2 = execute(p, robot, render=False), execute(p, robot, render=False)
    assert np.array_equal(r1["q_meas"], r2["q_meas"]) and r1["outcome"] == r2["outcome"]


def test_bimanual_few_shot_dataset_with_one_robot_episode(tmp_path, robot):
    """The few-shot regime: one robot demonstration beside human ones, in one dataset."""
    from innon.datasets.lerobot import LeRobotDataset

    root = tmp_path / "bimanual"
    summary = generate(root, "bimanual", n_human=1, n_robot=1, robot=robot, progress=False)
    assert summary["human"] == 1 and summary["robot"] == 1 and summary["robot_failed"] == 0
    ds = LeRobotDataset(root)
    eps = ds.episodes()
    assert [e["embodiment"] for e in eps] == ["human", "innon_humanoid"]
    check_instances(eps, "bimanual", 1, 1)
    for e in eps:
        fr = ds.frames(e["episode_index"])
        assert fr["observation.state"].shape == (e["length"], 59)
    assert not set(eps[1]["tasks"][0].split()) & OOD_WORDS
    # both hands move in both kinds of episode (a bimanual demonstration)
    from innon.space.layout import WRIST_POSITION

    for e in eps:
        s = ds.frames(e["episode_index"])["observation.state"]
        for side, sl in WRIST_POSITION.items():
            assert np.ptp(s[:, sl], axis=0).max() > 0.1, (e["embodiment"], side)


def test_pick_place_dataset_generates_and_loads(tmp_path, robot):
    from innon.datasets.lerobot import LeRobotDataset

    root = tmp_path / "pick_place"
    summary = generate(root, "pick_place", n_human=1, n_robot=1, robot=robot, progress=False)
    assert summary["human"] == 1 and summary["robot"] == 1 and summary["robot_failed"] == 0
    eps = LeRobotDataset(root).episodes()
    assert [e["embodiment"] for e in eps] == ["human", "innon_humanoid"]
    check_instances(eps, "pick_place", 1, 1)
