"""Training batches from unified datasets: a map-style torch Dataset plus the mixture sampler.

>>> ds = MixtureDataset.from_recipe("posttrain_ontask", LoaderConfig(action_horizon=50), root="data/")
>>> loader = torch.utils.data.DataLoader(ds, batch_size=32, sampler=ds.sampler(seed=0), num_workers=8)

Each sample (a dict, collated by torch's default collate) holds:

- ``observation.images.<cam>``: float32 (3, h, w) in [-1, 1] (resize-with-pad; pi0 augmentation
  when ``config.train`` and ``config.augment_in == "loader"``), for every camera of the dataset
  (or ``config.image_keys``); with ``augment_in="batch"`` the images are the evaluation ones and
  ``augment_wrist`` (ncam,) bool says which cameras are wrist cameras, for
  ``transforms.augment_batch`` on the collated batch (``dataset.batch_augment`` is its config);
- ``observation.state`` (59) float32 and ``observation.state_mask`` (59) bool;
- ``action`` (H, 59) float32 and ``action_mask`` (H, 59) bool, ``action_is_pad`` (H,) bool: steps
  past the episode's end repeat the last action and are masked;
- ``task`` (the language instruction), plus whatever the tokenizer hook returns for it;
- ``embodiment`` (name), ``embodiment_id`` (index into ``dataset.embodiments``, the normaliser's
  order), ``is_human``; ``source`` (recipe source id), ``source_id``; ``episode_index``,
  ``frame_index``, ``index`` (the global sample index).

State and action are normalised per embodiment (``config.normalization``) with statistics
merged over all sources from their ``meta/embodiment_stats.json``; ``dataset.normalizer``
unnormalises the model's outputs and is saved into checkpoints.

Opening checks everything that would otherwise fail hours into training: missing
``info.json``/episode table/videos, data rows vs episode lengths, video frame counts vs episode
lengths, absent or incomplete statistics; each error names the file (and episode).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from innon.space import keys as K
from innon.space.images import fit_size
from innon.space.keys import ACTION, ACTION_MASK, OBS_STATE, OBS_STATE_MASK

from .decoding import FrameDecoder, index_video
from .lerobot import DatasetError, LeRobotDataset
from .mixture import MixtureRecipe, MixtureSampler, MixtureSource, episode_task, get_recipe, select_episodes
from .normalize import Normalizer
from .stats import RunningStats, load_stats_state, merge_groups
from .transforms import AugmentConfig, ImageTransform, is_wrist_camera

Tokenizer = Callable[[str], Mapping[str, Any]]


class LoaderError(ValueError):
    """A dataset that cannot be trained on; the message names the file and episode."""


@dataclass(frozen=True)
class LoaderConfig:
    """How samples are built."""

    action_horizon: int = 50
    image_height: int = 224
    image_width: int = 224
    image_keys: tuple[str, ...] = ()  # empty: every camera of the datasets
    train: bool = True  # augmentation on (training) or off (evaluation)
    augment: AugmentConfig = AugmentConfig()
    # where training augmentation runs: per sample in the loader, or deferred to the collated batch
    # (``transforms.augment_batch`` on the training device, as openpi; the loader then does exactly
    # the evaluation image work)
    augment_in: Literal["loader", "batch"] = "loader"
    normalization: Literal["quantile", "zscore", "none"] = "quantile"
    verify_videos: bool = True  # index every video at open (checks frame counts; needed for speed too)
    seed: int = 0  # augmentation seed (with the epoch and the sample index)
    max_video_indices: int = 100_000  # LRU bound for lazily indexed videos (verify_videos=False)


@dataclass
class _Source:
    """One opened dataset, its kept episodes and their per-frame arrays (concatenated)."""

    id: str
    root: Path
    episodes: np.ndarray  # kept episode indices
    starts: np.ndarray  # first local sample of each kept episode
    lengths: np.ndarray
    rows: np.ndarray  # first row of each kept episode in the arrays below
    state: np.ndarray
    state_mask: np.ndarray
    action: np.ndarray
    action_mask: np.ndarray
    embodiment: list[str]
    task: list[str]
    videos: dict[str, list[str]]  # key -> path per kept episode
    video_first: dict[str, np.ndarray]  # key -> first frame of the episode in its file
    stats: dict[str, dict[str, RunningStats]] | None

    @property
    def size(self) -> int:
        return int(self.lengths.sum())


def kept_episodes(ds: LeRobotDataset, src: MixtureSource) -> list[dict]:
    """The episode rows of ``ds`` that pass the source's embodiment and task filters."""
    eps = ds.episodes()
    if not eps:
        raise LoaderError(f"{ds.root}: dataset has no episodes")
    kept = select_episodes(eps, src)
    if not kept:
        raise LoaderError(
            f"{ds.root}: no episode left after the filters embodiments={list(src.embodiments)} "
            f"tasks={list(src.tasks)} (dataset has {sorted({str(e.get('embodiment')) for e in eps})})"
        )
    return kept


def open_dataset(src: MixtureSource, root: Path) -> LeRobotDataset:
    try:
        return LeRobotDataset(root)
    except DatasetError as e:
        raise LoaderError(f"source {src.id!r}: {e}") from e
    except FileNotFoundError as e:
        raise LoaderError(f"source {src.id!r} ({root}): missing {e.filename}") from e


def _open_source(src: MixtureSource, root: Path, cfg: LoaderConfig, decoder: FrameDecoder) -> _Source:
    ds = open_dataset(src, root)
    kept = kept_episodes(ds, src)
    keys = list(cfg.image_keys) or list(ds.image_keys)
    for k in keys:
        if k not in ds.image_keys:
            raise LoaderError(f"{root}/meta/info.json: no camera {k!r} (has {ds.image_keys})")
    cols = {OBS_STATE: [], OBS_STATE_MASK: [], ACTION: [], ACTION_MASK: []}
    videos: dict[str, list[str]] = {k: [] for k in keys}
    first: dict[str, list[int]] = {k: [] for k in keys}
    for e in kept:
        k_ep = int(e["episode_index"])
        where = f"{root}: episode {k_ep}"
        try:
            fr = ds.frames(k_ep)
        except DatasetError as err:
            raise LoaderError(f"{where}: {err}") from err
        for name in cols:
            if name not in fr:
                raise LoaderError(f"{where}: data file lacks column {name!r}")
            if len(fr[name]) != e["length"]:
                raise LoaderError(f"{where}: {name} has {len(fr[name])} rows, episode length {e['length']}")
            cols[name].append(fr[name])
        for k in keys:
            path = ds.video_path(k_ep, k)
            if not path.is_file():
                raise LoaderError(f"{where}: video {k} missing: {path}")
            start = int(round(float(e[f"videos/{k}/from_timestamp"]) * ds.fps))
            if cfg.verify_videos:
                idx = decoder.index(path)
                if len(idx) < start + e["length"]:
                    raise LoaderError(
                        f"{where}: video {path} has {len(idx)} frames, episode needs {start}+{e['length']}"
                    )
            videos[k].append(str(path))
            first[k].append(start)
    stats = None
    stats_path = root / "meta" / "embodiment_stats.json"
    if cfg.normalization != "none":
        if ds.embodiment_stats is None:
            raise LoaderError(f"{stats_path}: missing; normalisation statistics are required")
        try:
            stats = load_stats_state(ds.embodiment_stats["state"], where=str(stats_path))
        except (KeyError, ValueError) as err:
            raise LoaderError(f"{stats_path}: unreadable statistics: {err}") from err
        for emb in {e.get("embodiment") for e in kept}:
            for feat in (OBS_STATE, ACTION):
                if feat not in stats.get(emb, {}):
                    raise LoaderError(f"{stats_path}: no {feat} statistics for embodiment {emb!r}")
    lengths = np.array([e["length"] for e in kept], np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    return _Source(
        id=src.id,
        root=root,
        episodes=np.array([e["episode_index"] for e in kept], np.int64),
        starts=starts,
        lengths=lengths,
        rows=starts.copy(),
        state=np.concatenate(cols[OBS_STATE]).astype(np.float32),
        state_mask=np.concatenate(cols[OBS_STATE_MASK]).astype(bool),
        action=np.concatenate(cols[ACTION]).astype(np.float32),
        action_mask=np.concatenate(cols[ACTION_MASK]).astype(bool),
        embodiment=[str(e.get("embodiment", "")) for e in kept],
        task=[episode_task(e) for e in kept],
        videos=videos,
        video_first={k: np.asarray(v, np.int64) for k, v in first.items()},
        stats=stats,
    )


class MixtureDataset(torch.utils.data.Dataset):
    """Map-style dataset over the (filtered) frames of several unified datasets.

    Global index = source offset + frame of the source's kept episodes; ``sampler()`` gives the
    weighted :class:`MixtureSampler` over exactly these indices.
    """

    def __init__(
        self,
        recipe: MixtureRecipe,
        config: LoaderConfig = LoaderConfig(),
        tokenizer: Tokenizer | None = None,
        normalizer: Normalizer | None = None,
    ):
        self.recipe = recipe
        self.config = config
        self.tokenizer = tokenizer
        self.decoder = FrameDecoder(max_indices=config.max_video_indices)
        self.sources = [_open_source(s, recipe.resolve(s), config, self.decoder) for s in recipe.sources]
        self.image_keys = tuple(self.sources[0].videos)
        for s in self.sources[1:]:
            if tuple(s.videos) != self.image_keys:
                raise LoaderError(
                    f"{s.root}: cameras {list(s.videos)} differ from {list(self.image_keys)} "
                    f"of {self.sources[0].root}; set LoaderConfig.image_keys"
                )
        self.sizes = np.array([s.size for s in self.sources], np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)[:-1]]).astype(np.int64)
        if normalizer is None and config.normalization != "none":
            merged = merge_groups(*(s.stats for s in self.sources if s.stats))
            merged = {
                e: {f: v for f, v in feats.items() if f in (OBS_STATE, ACTION)} for e, feats in merged.items()
            }
            normalizer = Normalizer.from_running(merged, mode=config.normalization)
        self.normalizer = normalizer
        used = sorted({e for s in self.sources for e in s.embodiment})
        self.embodiments: tuple[str, ...] = normalizer.embodiments if normalizer else tuple(used)
        missing = [e for e in used if e not in self.embodiments]
        if missing:
            raise LoaderError(f"the normaliser has no statistics for embodiments {missing}")
        if config.augment_in not in ("loader", "batch"):
            raise LoaderError(f"LoaderConfig.augment_in {config.augment_in!r}: expected 'loader' or 'batch'")
        per_sample = config.train and config.augment_in == "loader"
        self.transform = ImageTransform(config.image_height, config.image_width, per_sample, config.augment)
        self.wrist_cameras = tuple(is_wrist_camera(k) for k in self.image_keys)
        self.epoch = 0
        self._token_cache: dict[str, Mapping[str, Any]] = {}

    @classmethod
    def from_recipe(
        cls,
        recipe: str | Path | MixtureRecipe,
        config: LoaderConfig = LoaderConfig(),
        root: str | Path | None = None,
        tokenizer: Tokenizer | None = None,
        normalizer: Normalizer | None = None,
    ) -> MixtureDataset:
        if not isinstance(recipe, MixtureRecipe):
            recipe = get_recipe(recipe, root)
        elif root is not None:
            recipe = recipe.with_root(root)
        return cls(recipe, config, tokenizer, normalizer)

    @classmethod
    def from_paths(
        cls, paths: Sequence[str | Path], config: LoaderConfig = LoaderConfig(), **kw
    ) -> MixtureDataset:
        """Equal-weight mixture of dataset folders (ids are the folder names)."""
        srcs = tuple(MixtureSource(str(p), 1.0, name=f"{i}:{Path(p).name}") for i, p in enumerate(paths))
        return cls(MixtureRecipe("paths", srcs), config, **kw)

    # ------------------------------------------------------------------ sampling
    def __len__(self) -> int:
        return int(self.sizes.sum())

    def sampler(
        self,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
        samples_per_epoch: int | None = None,
        group: int = 1,
    ) -> MixtureSampler:
        """The recipe's weighted sampler over this dataset's indices (pass to DataLoader).

        ``group`` > 1 draws runs of ``group`` consecutive frames inside one video GOP (see
        :class:`MixtureSampler`): each GOP is decoded once for ``group`` samples.
        """
        blocks = [self._blocks(s, group) for s in range(len(self.sources))] if group > 1 else None
        return MixtureSampler(
            self.sizes,
            self.recipe.weights,
            seed,
            samples_per_epoch,
            rank,
            world_size,
            blocks=blocks,
            group=group,
        )

    def _blocks(self, s: int, group: int) -> tuple[np.ndarray, np.ndarray]:
        """Runs of <= group consecutive frames of source s that never cross a keyframe or an episode."""
        src = self.sources[s]
        key = self.image_keys[0] if self.image_keys else None
        starts, lengths = [], []
        for e in range(len(src.lengths)):
            T, base = int(src.lengths[e]), int(src.starts[e])
            cuts = {0}
            if key is not None:
                first = int(src.video_first[key][e])
                kf = self.decoder.index(src.videos[key][e]).keyframes - first
                cuts |= set(kf[(kf > 0) & (kf < T)].tolist())
            cuts = sorted(cuts) + [T]
            for a, b in zip(cuts[:-1], cuts[1:]):
                for c in range(a, b, group):
                    starts.append(base + c)
                    lengths.append(min(group, b - c))
        return np.asarray(starts, np.int64), np.asarray(lengths, np.int64)

    def set_epoch(self, epoch: int) -> None:
        """Reseed augmentation for a new epoch (call with the sampler's set_epoch)."""
        self.epoch = int(epoch)

    def locate(self, index: int) -> tuple[int, int, int]:
        """Global index -> (source, kept-episode position, frame within the episode)."""
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range 0..{len(self) - 1}")
        s = int(np.searchsorted(self.offsets, index, side="right") - 1)
        local = index - int(self.offsets[s])
        src = self.sources[s]
        e = int(np.searchsorted(src.starts, local, side="right") - 1)
        return s, e, local - int(src.starts[e])

    # ------------------------------------------------------------------ samples
    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        s, e, f = self.locate(index)
        src = self.sources[s]
        H = self.config.action_horizon
        T = int(src.lengths[e])
        row0 = int(src.rows[e])
        steps = f + np.arange(H)
        valid = steps < T
        rows = row0 + np.minimum(steps, T - 1)  # pad past the end with the last action, masked
        emb = src.embodiment[e]
        state = src.state[row0 + f]
        state_mask = src.state_mask[row0 + f]
        action = src.action[rows]
        action_mask = src.action_mask[rows] & valid[:, None]
        if self.normalizer is not None:
            state = self.normalizer.normalize(state, emb, OBS_STATE, mask=state_mask)
            action = self.normalizer.normalize(action, emb, ACTION, mask=action_mask)
        out: dict[str, Any] = {}
        rng = np.random.default_rng([self.config.seed, self.epoch, index]) if self.transform.train else None
        for k in self.image_keys:
            path = src.videos[k][e]
            # Evaluation (and batch augmentation) decodes the stored frame as it is: the transform
            # is then the project's one resize-with-pad, which the server and the model use too.
            # Per-sample augmentation decodes straight to the content size (swscale, one pass) and
            # warps at that scale.
            size = None
            if self.transform.train:
                vi = self.decoder.index(path)
                size = fit_size(vi.height, vi.width, self.config.image_height, self.config.image_width)
            img = self.decoder.frame(path, int(src.video_first[k][e]) + f, size=size)
            out[k] = self.transform(img, rng, wrist=is_wrist_camera(k))
        if self.batch_augment is not None:
            out[K.AUGMENT_WRIST] = torch.tensor(self.wrist_cameras, dtype=torch.bool)
        out.update(
            {
                OBS_STATE: torch.from_numpy(np.ascontiguousarray(state, np.float32)),
                OBS_STATE_MASK: torch.from_numpy(state_mask.copy()),
                ACTION: torch.from_numpy(np.ascontiguousarray(action, np.float32)),
                ACTION_MASK: torch.from_numpy(action_mask),
                K.ACTION_IS_PAD: torch.from_numpy(~valid),
                K.TASK: src.task[e],
                K.EMBODIMENT: emb,
                K.EMBODIMENT_ID: self.embodiments.index(emb),
                K.IS_HUMAN: emb == "human",
                K.SOURCE: src.id,
                K.SOURCE_ID: s,
                K.EPISODE_INDEX: int(src.episodes[e]),
                K.FRAME_INDEX: f,
                K.INDEX: index,
            }
        )
        if self.tokenizer is not None:
            out.update(self._tokens(src.task[e]))
        return out

    @property
    def batch_augment(self) -> AugmentConfig | None:
        """The augmentation the training step must apply to collated batches (None: none)."""
        cfg = self.config
        return cfg.augment if cfg.train and cfg.augment_in == "batch" else None

    def _tokens(self, task: str) -> Mapping[str, Any]:
        tok = self._token_cache.get(task)
        if tok is None:
            tok = dict(self.tokenizer(task))
            if len(self._token_cache) < 65536:
                self._token_cache[task] = tok
        return tok

    def describe(self) -> dict[str, Any]:
        """Sizes per source and embodiment (frames), for logs and `innon dataset mix`."""
        per_emb: dict[str, int] = {}
        for s in self.sources:
            for emb, n in zip(s.embodiment, s.lengths):
                per_emb[emb] = per_emb.get(emb, 0) + int(n)
        return {
            "sources": {s.id: int(s.size) for s in self.sources},
            "weights": dict(zip((s.id for s in self.sources), self.recipe.weights.tolist())),
            "embodiments": per_emb,
        }


def verify_video(path: str | Path) -> int:
    """Frame count of a video (indexing it); raises VideoError naming the file."""
    return len(index_video(path))
