"""The training loader on real LeRobot v3 datasets: chunks, masks, images, normalisation, faults."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from innon.datasets.decoding import FrameDecoder
from innon.datasets.loader import LoaderConfig, LoaderError, MixtureDataset
from innon.datasets.mixture import MixtureRecipe, MixtureSource
from innon.datasets.video import read_all
from innon.space import layout
from innon.space.images import image_to_model

from .conftest_pipeline import HUMAN_EPISODES, ROBOT_EPISODES, frame_image, write_dataset

EVAL = LoaderConfig(action_horizon=8, train=False, normalization="none")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipeline")
    write_dataset(root / "human", HUMAN_EPISODES)
    write_dataset(root / "robot", ROBOT_EPISODES)
    return root


def _recipe(data, **kw):
    return MixtureRecipe(
        "test",
        (MixtureSource("human", 0.7, **kw), MixtureSource("robot", 0.3)),
        root=str(data),
    )


def test_chunks_are_padded_and_masked_at_episode_ends(data):
    ds = MixtureDataset(_recipe(data), EVAL)
    assert len(ds) == 12 + 5 + 9 and ds.sizes.tolist() == [17, 9]
    H = 8
    for index in range(len(ds)):
        s, e, f = ds.locate(index)
        code, T, emb, task, grip = (HUMAN_EPISODES, ROBOT_EPISODES)[s][e]
        x = ds[index]
        steps = f + np.arange(H)
        valid = steps < T
        want = 100 * code + np.minimum(steps, T - 1) + 0.5  # padded with the last action
        got = x["action"].numpy()
        dims = np.ones(layout.DIM, bool)
        if grip:
            for side in layout.SIDES:
                dims[layout.FINGERTIPS[side]] = False
        offsets = np.linspace(0, 0.01, layout.DIM, dtype=np.float32)[dims]
        np.testing.assert_allclose(got[:, dims] - offsets, np.repeat(want[:, None], dims.sum(), 1), atol=1e-4)
        np.testing.assert_array_equal(x["action_is_pad"].numpy(), ~valid)
        np.testing.assert_array_equal(x["action_mask"].numpy(), valid[:, None] & dims[None])
        np.testing.assert_array_equal(x["observation.state_mask"].numpy(), dims)
        assert x["observation.state"][0].item() == pytest.approx(100 * code + f)
        assert (x["task"], x["embodiment"], x["frame_index"]) == (task, emb, f)
        assert x["source"] == ("human", "robot")[s] and x["source_id"] == s
        assert x["is_human"] == (emb == "human")
        assert ds.embodiments[x["embodiment_id"]] == emb
    # The last frame of an episode: only the first step of its chunk is real.
    last = ds[11]
    assert last["action_is_pad"].tolist() == [False] + [True] * 7


def test_images_are_the_right_frames_resized_with_pad(data):
    ds = MixtureDataset(_recipe(data), EVAL)
    for index in (0, 7, 11, 12, 16, 17, 25):
        s, e, f = ds.locate(index)
        code = (HUMAN_EPISODES, ROBOT_EPISODES)[s][e][0]
        img = ds[index]["observation.images.head"]
        assert img.shape == (3, 224, 224) and img.dtype == torch.float32
        assert img.min() >= -1 and img.max() <= 1
        want = image_to_model(frame_image(code, f), 224, 224)
        # h264 at crf 20 on a smooth image: within a few grey levels; neighbouring frames differ by 12.
        assert (img - want)[:, 30:190].abs().mean() < 0.03, index
        np.testing.assert_array_equal(img[:, :20].numpy(), -1.0)  # padding band (224x168 content)


def test_fast_decoder_is_pixel_exact_against_sequential_decoding(data):
    ds = MixtureDataset(_recipe(data), EVAL)
    path = ds.sources[0].videos["observation.images.head"][0]
    ref = read_all(path)
    dec = FrameDecoder()
    order = np.random.default_rng(0).permutation(np.r_[np.arange(len(ref)), [3, 4, 5, 11, 0]])
    for i in order:
        np.testing.assert_array_equal(dec.frame(path, int(i)), ref[i])
    assert dec.stats["fallback"] == 0 and dec.stats["indexed"] == 1


def test_fast_decoder_keeps_a_bounded_set_of_open_videos(data):
    import os

    ds = MixtureDataset(_recipe(data), EVAL)
    paths = list(dict.fromkeys(ds.sources[0].videos["observation.images.head"]))
    assert len(paths) == 2
    refs = {p: read_all(p) for p in paths}

    def open_fds() -> int:
        return len(os.listdir("/proc/self/fd"))

    before = open_fds()
    dec = FrameDecoder(max_files=1)
    for rnd in range(3):
        for p in paths:  # round robin over more videos than descriptors: each is reopened
            np.testing.assert_array_equal(dec.frame(p, rnd), refs[p][rnd])
            assert open_fds() - before <= 1
    dec.close()
    assert open_fds() == before
    # the dataset's own descriptors (videos and frame cache) go with close(), and come back on use
    ds[0]
    assert open_fds() > before
    ds.close()
    assert open_fds() == before
    ds[0]
    ds.close()


def test_training_augmentation_is_seeded_and_off_at_evaluation(data):
    train = LoaderConfig(action_horizon=4, train=True, normalization="none", seed=3)
    a, b = MixtureDataset(_recipe(data), train), MixtureDataset(_recipe(data), train)
    x1, x2 = a[5]["observation.images.head"], b[5]["observation.images.head"]
    torch.testing.assert_close(x1, x2)  # same seed, epoch and index
    assert not torch.allclose(a[6]["observation.images.head"], x1)
    a.set_epoch(1)
    assert not torch.allclose(a[5]["observation.images.head"], x1)
    ev = MixtureDataset(_recipe(data), EVAL)
    torch.testing.assert_close(ev[5]["observation.images.head"], ev[5]["observation.images.head"])
    assert (ev[5]["observation.images.head"] - x1).abs().mean() > 0.01


def test_augmentation_deferred_to_the_batch_leaves_the_evaluation_images(data):
    cfg = LoaderConfig(action_horizon=4, train=True, normalization="none", augment_in="batch")
    ds = MixtureDataset(_recipe(data), cfg)
    assert ds.batch_augment == cfg.augment and ds.wrist_cameras == (False,)
    ev = MixtureDataset(_recipe(data), EVAL)
    x = ds[5]
    torch.testing.assert_close(x["observation.images.head"], ev[5]["observation.images.head"])
    assert x["augment_wrist"].tolist() == [False]
    assert ev.batch_augment is None and "augment_wrist" not in ev[5]
    off = MixtureDataset(_recipe(data), dataclasses.replace(cfg, train=False))
    assert off.batch_augment is None  # off at evaluation
    with pytest.raises(LoaderError, match="augment_in"):
        MixtureDataset(_recipe(data), dataclasses.replace(cfg, augment_in="gpu"))


def test_uint8_images_are_the_float_ones_before_their_scaling(data):
    # what the recipes hand the device: the canvas the model scales there, bit for bit the float
    # images (evaluation and batch-augmentation modes), padding 0 (-> -1)
    from innon.space.images import canvas_to_model

    ev = MixtureDataset(_recipe(data), EVAL)
    for cfg in (EVAL, LoaderConfig(action_horizon=8, train=True, normalization="none", augment_in="batch")):
        u8 = MixtureDataset(_recipe(data), dataclasses.replace(cfg, image_dtype="uint8"))
        for index in (0, 11, 16, 25):
            img = u8[index]["observation.images.head"]
            assert img.shape == (3, 224, 224) and img.dtype == torch.uint8
            assert torch.equal(canvas_to_model(img), ev[index]["observation.images.head"])
            assert int(img[:, :20].max()) == 0
    per_sample = LoaderConfig(action_horizon=4, train=True, image_dtype="uint8")
    with pytest.raises(LoaderError, match="image_dtype 'uint8' needs the images unaugmented"):
        MixtureDataset(_recipe(data), per_sample)
    with pytest.raises(LoaderError, match="image_dtype 'float16'"):
        MixtureDataset(_recipe(data), dataclasses.replace(EVAL, image_dtype="float16"))


def test_a_null_instruction_falls_back_to_the_first_lerobot_task(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = tmp_path / "human"
    write_dataset(root, HUMAN_EPISODES)
    (table_path,) = (root / "meta" / "episodes").rglob("*.parquet")
    t = pq.read_table(table_path)
    want = t.column("tasks")[0].as_py()[0]
    instr = pa.array(
        [None] + t.column("instruction").to_pylist()[1:], type=t.schema.field("instruction").type
    )
    pq.write_table(t.set_column(t.schema.get_field_index("instruction"), "instruction", instr), table_path)
    ds = MixtureDataset.from_paths([root], EVAL)
    assert ds[0]["task"] == want != "None"


def test_normalised_outputs_use_merged_per_embodiment_stats(data):
    cfg = LoaderConfig(action_horizon=4, train=False, normalization="zscore")
    ds = MixtureDataset(_recipe(data), cfg)
    assert ds.normalizer.embodiments == ("g1_inspire", "human")
    x = ds[3]
    raw = MixtureDataset(_recipe(data), dataclasses.replace(EVAL, action_horizon=4))[3]
    back = ds.normalizer.unnormalize(x["action"], x["embodiment"], "action", mask=x["action_mask"])
    m = x["action_mask"]
    torch.testing.assert_close(back[m], raw["action"][m], atol=1e-4, rtol=0)
    # Human actions over both human episodes (17 frames) have zero mean after normalisation.
    states = torch.stack([ds[i]["observation.state"] for i in range(17)])
    assert states[:, 0].mean().abs() < 1e-4
    # The robot's never-valid fingertip slots pass through untouched (they hold NaN here).
    r = ds[20]
    assert torch.isnan(r["observation.state"][layout.FINGERTIPS["left"]]).all()


def test_filters_and_tokenizer_hook(data):
    calls = []

    def tok(text):
        calls.append(text)
        return {"tokens": torch.tensor([len(text)]), "token_mask": torch.tensor([True])}

    ds = MixtureDataset(_recipe(data, tasks=("wipe the table",)), EVAL, tokenizer=tok)
    assert ds.sizes.tolist() == [5, 9]
    x = ds[0]
    assert x["task"] == "wipe the table" and x["tokens"].item() == len("wipe the table")
    ds[1]
    assert calls == ["wipe the table"]  # cached per instruction
    only_robot = MixtureDataset(
        MixtureRecipe("r", (MixtureSource("robot", 1.0, embodiments=("g1_inspire",)),), root=str(data)), EVAL
    )
    assert len(only_robot) == 9
    with pytest.raises(LoaderError, match="no episode left"):
        MixtureDataset(
            MixtureRecipe("r", (MixtureSource("robot", 1, embodiments=("human",)),), root=str(data))
        )


def test_dataloader_with_workers_and_sampler(data):
    ds = MixtureDataset(_recipe(data), LoaderConfig(action_horizon=6, train=True, normalization="quantile"))
    ds[0]  # decode in the parent first: forked workers must not inherit a threaded swscale context
    sampler = ds.sampler(seed=0, samples_per_epoch=20)
    loader = torch.utils.data.DataLoader(ds, batch_size=5, sampler=sampler, num_workers=2, timeout=60)
    batches = list(loader)
    assert len(batches) == 4
    b = batches[0]
    assert b["observation.images.head"].shape == (5, 3, 224, 224)
    assert b["action"].shape == (5, 6, 59) and b["action_mask"].dtype == torch.bool
    src = torch.cat([x["source_id"] for x in batches])
    assert (src == 0).sum().item() == 14  # 0.7 of 20
    # Same indices as the sampler alone (the sampler runs in the main process).
    idx = torch.cat([x["index"] for x in batches]).numpy()
    np.testing.assert_array_equal(idx, ds.sampler(seed=0, samples_per_epoch=20).indices(20))


def _copy(data, tmp_path, name):
    dst = tmp_path / name
    shutil.copytree(data / name, dst)
    return dst


def test_missing_video_is_reported_at_open(data, tmp_path):
    root = _copy(data, tmp_path, "robot")
    video = next((root / "videos").rglob("*.mp4"))
    video.unlink()
    recipe = MixtureRecipe("r", (MixtureSource(str(root)),))
    with pytest.raises(
        LoaderError, match=r"episode 0: video observation.images.head missing: .*file-000.mp4"
    ):
        MixtureDataset(recipe, EVAL)


def test_short_video_is_reported_at_open(data, tmp_path):
    root = _copy(data, tmp_path, "robot")
    video = next((root / "videos").rglob("*.mp4"))
    other = next((data / "human" / "videos").rglob("file-001.mp4"))  # the 5-frame episode
    shutil.copy(other, video)
    with pytest.raises(LoaderError, match=r"has 5 frames, episode needs 0\+9"):
        MixtureDataset(MixtureRecipe("r", (MixtureSource(str(root)),)), EVAL)


def test_length_mismatch_is_reported_at_open(data, tmp_path):
    import pyarrow.parquet as pq

    root = _copy(data, tmp_path, "robot")
    path = next((root / "data").rglob("*.parquet"))
    t = pq.read_table(path)
    pq.write_table(t.slice(0, 7), path)
    with pytest.raises(LoaderError, match=r"episode 0.*7 rows.*9"):
        MixtureDataset(MixtureRecipe("r", (MixtureSource(str(root)),)), EVAL)


def test_absent_statistics_are_reported_at_open(data, tmp_path):
    root = _copy(data, tmp_path, "robot")
    (root / "meta" / "embodiment_stats.json").unlink()
    recipe = MixtureRecipe("r", (MixtureSource(str(root)),))
    with pytest.raises(LoaderError, match=r"embodiment_stats.json: missing"):
        MixtureDataset(recipe, LoaderConfig(normalization="quantile"))
    MixtureDataset(recipe, EVAL)  # fine without normalisation
    stats = json.loads((data / "robot" / "meta" / "embodiment_stats.json").read_text())
    del stats["state"]["groups"]["g1_inspire"]["action"]
    (root / "meta" / "embodiment_stats.json").write_text(json.dumps(stats))
    with pytest.raises(LoaderError, match=r"no action statistics for embodiment 'g1_inspire'"):
        MixtureDataset(recipe, LoaderConfig(normalization="zscore"))


def test_missing_dataset_is_reported(tmp_path):
    with pytest.raises(LoaderError, match="info.json"):
        MixtureDataset(MixtureRecipe("r", (MixtureSource(str(tmp_path / "nope")),)), EVAL)


def test_dataset_pickles_for_spawned_workers(data):
    import pickle

    ds = MixtureDataset(_recipe(data), EVAL)
    before = ds[3]
    clone = pickle.loads(pickle.dumps(ds))  # after decoding: FFmpeg objects must not travel
    torch.testing.assert_close(clone[3]["observation.images.head"], before["observation.images.head"])
    assert clone.decoder.stats["indexed"] == ds.decoder.stats["indexed"]  # indices travelled
