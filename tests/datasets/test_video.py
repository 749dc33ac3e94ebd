"""Video I/O: short-GOP encoding, random frame access, 4:3 centre crop + area resize, intrinsics."""

from __future__ import annotations

import numpy as np
import pytest

from innon.datasets.video import (
    VideoError,
    VideoReader,
    VideoSpec,
    adjust_intrinsics,
    area_resize,
    crop_box_4x3,
    crop_resize,
    encode_video,
    read_all,
    read_frames,
)


def moving_frames(n: int, h: int = 48, w: int = 64) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    f = [((np.sin(xx / 5 + k / 3) + np.cos(yy / 4 - k / 5)) * 60 + 128) for k in range(n)]
    return np.repeat(np.stack(f)[..., None], 3, -1).clip(0, 255).astype(np.uint8)


def test_random_access_equals_sequential_and_gop_is_fixed(tmp_path):
    frames = moving_frames(30)
    p = tmp_path / "v.mp4"
    assert encode_video(p, frames, fps=30, spec=VideoSpec(gop=4)) == 30
    seq = read_all(p)
    assert seq.shape == frames.shape
    assert np.abs(seq.astype(int) - frames).mean() < 6  # lossy but close
    with VideoReader(p) as r:
        assert list(r.info.keyframes) == list(range(0, 30, 4))
        np.testing.assert_allclose(r.timestamps, np.arange(30) / 30, atol=1e-6)
        idx = np.array([17, 3, 3, 29, 0, 18, 5])
        np.testing.assert_array_equal(r.read(idx), seq[idx])
        for i in (25, 2, 11):
            np.testing.assert_array_equal(r.read([i])[0], seq[i])


def test_encoding_is_deterministic(tmp_path):
    frames = moving_frames(10)
    encode_video(tmp_path / "a.mp4", frames)
    encode_video(tmp_path / "b.mp4", frames)
    assert (tmp_path / "a.mp4").read_bytes() == (tmp_path / "b.mp4").read_bytes()


def test_crop_box_and_area_resize():
    assert crop_box_4x3(1080, 1920) == (0, 240, 1080, 1440)
    assert crop_box_4x3(720, 1280) == (0, 160, 720, 960)
    assert crop_box_4x3(480, 320) == (120, 0, 240, 320)
    rng = np.random.default_rng(0)
    x = rng.integers(0, 256, (2, 720, 960, 3), dtype=np.uint8)
    y = area_resize(x, 240, 320)
    want = x.reshape(2, 240, 3, 320, 3, 3).astype(np.float64).mean(axis=(2, 4))
    assert np.abs(y - want).max() <= 0.5 + 1e-9
    big = rng.integers(0, 256, (1, 1080, 1920, 3), dtype=np.uint8)
    out = crop_resize(big)
    assert out.shape == (1, 240, 320, 3)
    # non-integer factor (4.5): box filter = exact area average, checked on a smooth image
    ramp = np.broadcast_to(np.linspace(0, 255, 1920)[None, :, None], (1080, 1920, 3)).astype(np.uint8)[None]
    r = crop_resize(ramp)[0, 0, :, 0].astype(float)
    src = ramp[0, 0, 240:1680, 0].astype(float)
    want_r = np.array([src[int(np.floor(i * 4.5)) : int(np.ceil((i + 1) * 4.5))].mean() for i in range(320)])
    assert np.abs(r - want_r).max() < 1.5


def test_adjust_intrinsics_maps_pixel_centres():
    K = np.array([[1000.0, 0, 959.5], [0, 1000.0, 539.5], [0, 0, 1]])
    K2 = adjust_intrinsics(K, 1080, 1920)
    # the image centre stays the centre of the output image
    np.testing.assert_allclose(K2[:2, 2], [159.5, 119.5])
    np.testing.assert_allclose([K2[0, 0], K2[1, 1]], [1000 * 320 / 1440, 1000 * 240 / 1080])


def test_corrupt_and_missing_videos(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video at all" * 10)
    with pytest.raises(VideoError, match="bad.mp4"):
        VideoReader(bad)
    with pytest.raises(VideoError, match="not found"):
        VideoReader(tmp_path / "none.mp4")
    with pytest.raises(VideoError, match="uint8"):
        encode_video(tmp_path / "x.mp4", np.zeros((2, 8, 8, 3), np.float32))
    assert not list(tmp_path.glob(".*tmp*"))


def test_decode_resized_matches_exact_path(tmp_path):
    """The converters' FFmpeg crop + area path agrees with the exact numpy/Pillow path."""
    from innon.datasets.video import decode_resized

    frames = moving_frames(6, 480, 1280)  # 8:3, like a side-by-side stereo pair of 4:3 views (downscaled)
    p = tmp_path / "s.mp4"
    encode_video(p, frames, spec=VideoSpec(crf=10))
    dec = read_all(p)
    got = decode_resized(p, [0, 2, 2, 5])
    want = crop_resize(dec[[0, 2, 2, 5]])
    assert got.shape == (4, 240, 320, 3)
    assert np.abs(got.astype(int) - want).mean() < 2.0
    left = decode_resized(p, [1], region=(0, 0, 480, 640))
    assert np.abs(left.astype(int) - crop_resize(dec[1:2, :, :640])).mean() < 2.0
    with pytest.raises(VideoError, match="frame 9 requested"):
        decode_resized(p, [9])


def _decode_in_forked_child(path, index: int, conn) -> None:
    conn.send(read_frames(path, [index])[0])
    conn.close()


def test_reader_decodes_in_a_forked_worker_after_the_parent_decoded(tmp_path):
    # A forked DataLoader worker must not inherit a threaded swscale context from the parent
    # (PyAV's shared one): the child would block forever on its first RGB conversion.
    import multiprocessing as mp

    frames = np.random.default_rng(0).integers(0, 255, (8, 240, 320, 3), np.uint8)
    p = tmp_path / "v.mp4"
    encode_video(p, frames)
    seq = read_all(p)  # the parent converts frames first
    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_decode_in_forked_child, args=(p, 5, send))
    child.start()
    try:
        assert recv.poll(60), "forked worker hung decoding a frame"
        np.testing.assert_array_equal(recv.recv(), seq[5])
    finally:
        child.join(5)
        if child.is_alive():
            child.kill()
    assert child.exitcode == 0


def test_default_encoding_is_all_intra(tmp_path):
    p = tmp_path / "v.mp4"
    encode_video(p, moving_frames(9))
    with VideoReader(p) as r:
        assert list(r.info.keyframes) == list(range(9))
        assert list(r.read([8, 0, 4])[:, 0, 0, 0]) == list(read_all(p)[[8, 0, 4], 0, 0, 0])


@pytest.mark.parametrize("fast", [True, False])
def test_fast_decode_is_x264s_fastdecode_tuning_and_recorded(tmp_path, fast):
    # the options x264 writes into its SEI say what the decoder will have to do
    p = tmp_path / "v.mp4"
    spec = VideoSpec(fast_decode=fast)
    encode_video(p, moving_frames(9), spec=spec)
    sei = p.read_bytes()
    assert (b"cabac=0" in sei, b"deblock=0" in sei) == (fast, fast)
    assert (b"cabac=1" in sei, b"deblock=1" in sei) == (not fast, not fast)
    assert spec.info(48, 64, 30)["video.fast_decode"] == int(fast)
    assert VideoSpec().fast_decode  # the writer's default
    with VideoReader(p) as r:  # still all-intra, and random access still exact
        assert list(r.info.keyframes) == list(range(9))
        np.testing.assert_array_equal(r.read([5, 1])[:, ..., 0], read_all(p)[[5, 1], ..., 0])
