"""Fast random-access frame decoding for training: packet indices + one shared decoder per worker.

Opening an mp4 (probing, parsing the moov atom) costs ~5 ms, more than decoding the few frames a
short-GOP video needs for a random frame. So instead of opening a container per sample (the
naive way) or keeping thousands of containers open, :class:`FrameDecoder`:

1. indexes each video ONCE (byte offset, size and keyframe flag of every packet, plus the codec's
   extradata) and keeps the indices in a bounded LRU (~20 bytes per frame);
2. reads the packets from the keyframe before the target to the target with one ``pread`` and
   feeds them to a decoder context SHARED by all videos with the same codec parameters (every
   video of a unified dataset has the same), created once per worker process;
3. continues decoding forward without re-reading when the next request is later in the same GOP.

Requires decode order == display order (no B-frames), which the unified writer guarantees
(``bframes=0``); a video that violates it is decoded through ``video.VideoReader`` instead.
Memory is bounded by the index LRU and the few decoder contexts. See docs/PIPELINE.md.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .video import VideoError, VideoReader, open_video


@dataclass(frozen=True)
class PacketIndex:
    """Where every frame's packet lies in one video file (display order)."""

    path: str
    pos: np.ndarray  # (T,) int64 byte offsets
    size: np.ndarray  # (T,) int64 byte sizes
    keyframes: np.ndarray  # sorted frame indices of keyframes
    codec: str
    extradata: bytes
    height: int
    width: int
    in_order: bool  # decode order == display order (no B-frames) and packets carry offsets

    def __len__(self) -> int:
        return len(self.pos)


def index_video(path: str | Path) -> PacketIndex:
    """Demux (no decoding) a video's packets into a :class:`PacketIndex`."""
    path = Path(path)
    with open_video(path) as (c, s):
        pts, pos, size, key = [], [], [], []
        for p in c.demux(s):
            if p.pts is None or p.size == 0:
                continue
            pts.append(p.pts)
            pos.append(p.pos if p.pos is not None else -1)
            size.append(p.size)
            key.append(p.is_keyframe)
        cc = s.codec_context
        codec, extradata, h, w = cc.name, bytes(cc.extradata or b""), cc.height, cc.width
    if not pts:
        raise VideoError(path, "video has no frames")
    pts_a = np.asarray(pts, np.int64)
    pos_a = np.asarray(pos, np.int64)
    in_order = bool(np.all(np.diff(pts_a) > 0) and (pos_a >= 0).all() and key[0])
    order = np.argsort(pts_a, kind="stable")
    keys = np.asarray(key, bool)[order]
    keys[0] = True
    return PacketIndex(
        str(path),
        pos_a[order],
        np.asarray(size, np.int64)[order],
        np.flatnonzero(keys),
        codec,
        extradata,
        h,
        w,
        in_order,
    )


class FrameDecoder:
    """Decode single frames of many videos at random, with bounded memory. One per worker process."""

    def __init__(
        self, max_indices: int = 4096, max_contexts: int = 4, fallback_readers: int = 4, max_files: int = 64
    ):
        self.max_indices = max_indices
        self.max_contexts = max_contexts
        self.fallback_readers = fallback_readers
        self.max_files = max_files
        # open descriptors of the latest videos read (pread needs no file position, so a forked
        # worker may use the parent's): an open + close per sample costs more than the read
        self._files: OrderedDict[str, int] = OrderedDict()
        self._indices: OrderedDict[str, PacketIndex] = OrderedDict()
        self._contexts: OrderedDict[tuple[str, bytes], list] = OrderedDict()  # key -> [ctx, path, last]
        self._fallback: OrderedDict[str, VideoReader] = OrderedDict()
        self._pid = os.getpid()
        self._forked: list = []
        self._reformatter = None  # our own swscale context: PyAV's shared one may own threads
        self.stats = {"indexed": 0, "decoded": 0, "continued": 0, "fallback": 0}

    def __getstate__(self) -> dict:
        # Picklable for spawn-started DataLoader workers: indices travel, FFmpeg objects do not.
        state = self.__dict__.copy()
        state.update(
            _contexts=OrderedDict(),
            _fallback=OrderedDict(),
            _files=OrderedDict(),
            _reformatter=None,
            _forked=[],
            _pid=-1,
        )
        return state

    def _check_fork(self) -> None:
        # Decoder contexts must not be shared across a fork (DataLoader workers): start afresh.
        # Packet indices are plain arrays and stay (copy-on-write shared with the parent).
        if os.getpid() != self._pid:
            # Never free the parent's contexts in the child (FFmpeg teardown after fork can hang):
            # keep them referenced and unused.
            self._forked.append((self._contexts, self._fallback, self._reformatter))
            self._contexts = OrderedDict()
            self._fallback = OrderedDict()
            self._reformatter = None
            self._pid = os.getpid()

    def index(self, path: str | Path) -> PacketIndex:
        self._check_fork()
        key = str(path)
        idx = self._indices.get(key)
        if idx is None:
            idx = index_video(key)
            self.stats["indexed"] += 1
            self._indices[key] = idx
            while len(self._indices) > self.max_indices:
                self._indices.popitem(last=False)
        else:
            self._indices.move_to_end(key)
        return idx

    def frame(self, path: str | Path, i: int, size: tuple[int, int] | None = None) -> np.ndarray:
        """Frame ``i`` (display order) of ``path`` as uint8 (H, W, 3) RGB.

        ``size`` (h, w): resize with swscale's area filter in the same pass as the colour
        conversion (much cheaper than resizing the RGB frame afterwards).
        """
        idx = self.index(path)
        n = len(idx)
        if not 0 <= i < n:
            raise VideoError(path, f"frame index {i} out of range 0..{n - 1}")
        if not idx.in_order:
            img = self._fallback_frame(idx.path, i)
            if size is not None and img.shape[:2] != tuple(size):
                from .transforms import resize_uint8

                img = resize_uint8(img, *size)
            return img
        return self._decode(idx, int(i), size)

    def frames(self, path: str | Path, indices) -> np.ndarray:
        """Several frames of one video, uint8 (n, H, W, 3), decoded in ascending order."""
        indices = np.asarray(indices, np.int64).reshape(-1)
        idx = self.index(path)
        out = np.empty((len(indices), idx.height, idx.width, 3), np.uint8)
        for j in np.argsort(indices, kind="stable"):
            out[j] = self.frame(path, int(indices[j]))
        return out

    def _context(self, idx: PacketIndex) -> list:
        import av

        key = (idx.codec, idx.extradata)
        entry = self._contexts.get(key)
        if entry is None:
            ctx = av.CodecContext.create(idx.codec, "r")
            if idx.extradata:
                ctx.extradata = idx.extradata
            ctx.thread_count = 1  # frame threading would delay output; workers give the parallelism
            entry = [ctx, None, -1]
            self._contexts[key] = entry
            while len(self._contexts) > self.max_contexts:
                self._contexts.popitem(last=False)
        else:
            self._contexts.move_to_end(key)
        return entry

    def _decode(self, idx: PacketIndex, i: int, size: tuple[int, int] | None = None) -> np.ndarray:
        import av

        self._check_fork()
        entry = self._context(idx)
        ctx, last_path, last = entry
        kf = idx.keyframes
        # all-intra (the writer's GOP 1): every frame is its own keyframe, no search
        k = i if len(kf) == len(idx.pos) else int(kf[kf.searchsorted(i, side="right") - 1])
        if last_path == idx.path and k <= last < i:
            start = last + 1  # same GOP, ahead of the decoder: keep going
            self.stats["continued"] += 1
        else:
            start = k
        lo, hi = int(idx.pos[start]), int(idx.pos[i] + idx.size[i])
        try:
            buf = os.pread(self._descriptor(idx.path), hi - lo, lo)
        except OSError as e:
            self._close_file(idx.path)
            raise VideoError(idx.path, f"cannot read: {e}") from e
        frame = None
        try:
            for j in range(start, i + 1):
                a = int(idx.pos[j]) - lo
                for f in ctx.decode(av.Packet(buf[a : a + int(idx.size[j])])):
                    frame = f
        except av.error.FFmpegError as e:
            entry[1], entry[2] = None, -1
            raise VideoError(idx.path, f"corrupt video data near frame {i}: {e}") from e
        self.stats["decoded"] += i + 1 - start
        if frame is None:
            # The decoder held frames back (should not happen without B-frames): drop this context.
            self._contexts.pop((idx.codec, idx.extradata), None)
            return self._fallback_frame(idx.path, i)
        entry[1], entry[2] = idx.path, i
        return self._to_rgb(frame, size)

    def _descriptor(self, path: str) -> int:
        fd = self._files.get(path)
        if fd is None:
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
            self._files[path] = fd
            while len(self._files) > self.max_files:
                os.close(self._files.popitem(last=False)[1])
        else:
            self._files.move_to_end(path)
        return fd

    def _close_file(self, path: str) -> None:
        fd = self._files.pop(path, None)
        if fd is not None:
            os.close(fd)

    def _to_rgb(self, frame, size: tuple[int, int] | None = None) -> np.ndarray:
        # One single-threaded swscale context per process: a threaded one created before a
        # DataLoader fork leaves dead worker threads behind and hangs the child.
        if self._reformatter is None:
            from av.video.reformatter import VideoReformatter

            self._reformatter = VideoReformatter()
        if size is None or tuple(size) == (frame.height, frame.width):
            return self._reformatter.reformat(frame, format="rgb24", threads=1).to_ndarray()
        h, w = size
        out = self._reformatter.reformat(
            frame, width=w, height=h, format="rgb24", interpolation="AREA", threads=1
        )
        return out.to_ndarray()

    def _fallback_frame(self, path: str, i: int) -> np.ndarray:
        self.stats["fallback"] += 1
        r = self._fallback.get(path)
        if r is None:
            r = VideoReader(path)
            self._fallback[path] = r
            while len(self._fallback) > self.fallback_readers:
                self._fallback.popitem(last=False)[1].close()
        else:
            self._fallback.move_to_end(path)
        return r.read([i])[0]

    def __del__(self):
        files = getattr(self, "_files", {})
        while files:
            try:
                os.close(files.popitem()[1])
            except OSError:
                pass

    def close(self) -> None:
        while self._files:  # each forgotten before its close: a failed close is never retried
            os.close(self._files.popitem()[1])
        for r in self._fallback.values():
            r.close()
        self._fallback.clear()
        self._contexts.clear()
