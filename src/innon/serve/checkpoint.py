"""Loading a Human0 checkpoint for serving: ``load_policy(checkpoint_dir)``.

A checkpoint directory holds ``config.json`` + ``model.safetensors`` (``Human0.save_pretrained``
or a training checkpoint ``RUN/checkpoints/step_XXXXXXXX``, whose ``ema.safetensors`` is preferred
when present), ``normalizer.json`` (``innon.datasets.normalize.Normalizer``; looked up in the
directory, then its parent) and optionally ``tokenizer.json``. A training run directory
(``RUN`` with ``checkpoints/``) resolves to its newest complete checkpoint. An optional
``serve.json`` may set ``cameras`` (the model's camera slots, default ``["head"]``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from innon.errors import UserError
from innon.space import keys as K
from innon.space.images import image_to_canvas, stack_canvases
from innon.space.layout import DIM

from .policy import HUMAN, Policy, RobotCache, ServeConfigError
from .protocol import PolicyError

NORMALIZER_FILE = "normalizer.json"
SERVE_FILE = "serve.json"
STATE_FEATURE = K.OBS_STATE  # the normaliser's feature names
ACTION_FEATURE = K.ACTION


class CheckpointError(UserError, ValueError):
    """A checkpoint directory that cannot be served; names the file and the problem."""


class Human0Predictor:
    """Observation -> de-normalised (H, 59) action chunk with a Human0 model.

    Images are resized with padding to the model's resolution (openpi's resize_with_pad) and scaled
    to [-1, 1]; cameras the model has slots for but the client did not send are masked out. The
    state is normalised with the embodiment's statistics and the actions are unnormalised with the
    same; an embodiment the checkpoint has no statistics for is refused (never another's stats).
    ``seed`` fixes the flow-matching noise of every request (reproducible replies).
    """

    def __init__(
        self,
        model,
        normalizer,
        *,
        cameras: Sequence[str] = ("head",),
        num_steps: int | None = None,
        seed: int | None = None,
    ):
        import torch

        if num_steps is not None and (
            isinstance(num_steps, bool) or not isinstance(num_steps, int) or num_steps < 1
        ):
            # 0 or fewer Euler steps would return the seed noise as the action chunk
            raise ServeConfigError(
                f"num_steps {num_steps!r}: must be a positive integer (or None: the config's)"
            )

        self.torch = torch
        self.model = model.eval()
        self.normalizer = normalizer
        self.cameras = tuple(cameras)
        self.num_steps = num_steps
        self.seed = seed
        cfg = model.cfg
        self.horizon, self.action_dim = cfg.action_horizon, cfg.action_dim
        self.image_size = cfg.vision.image_size
        if self.action_dim != DIM or cfg.state_dim != DIM:
            raise CheckpointError(
                f"config {cfg.name}: serving needs the {DIM}-d human-centric space, not {self.action_dim}"
            )

    def stats_embodiment(self, embodiment: str) -> str:
        have = self.normalizer.embodiments
        if embodiment not in have:
            raise PolicyError(
                f"field 'embodiment': the checkpoint has no statistics for {embodiment[:64]!r}; it knows {list(have)}"
            )
        return embodiment

    def batch(
        self, images: dict[str, np.ndarray], prompt: str, state: np.ndarray, mask: np.ndarray, embodiment: str
    ):
        torch = self.torch
        s = self.image_size
        dev, dt = self.model.device, self.model.dtype
        frames, present = [], []
        for cam in self.cameras:
            img = images.get(cam)
            if img is None:
                # black (-1), masked; channels-last like the canvases beside it
                frames.append(torch.zeros((s, s, 3), dtype=torch.uint8).movedim(-1, -3))
                present.append(False)
                continue
            # the loader's own canvas (8-bit resize, on the CPU), scaled by the model on its device
            # as in training: the model sees what it was trained on, bit for bit, and a quarter of
            # the float bytes cross to the device
            frames.append(image_to_canvas(img, s, s))
            present.append(True)
        key = self.stats_embodiment(embodiment)
        norm_state = self.normalizer.normalize(state[None].astype(np.float32), key, STATE_FEATURE, mask[None])
        from innon.model.tokenizer import PromptTooLongError

        try:  # a prompt longer than the model's limit is the client's error, never a silent cut
            tokens, token_mask = self.model.tokenize([prompt], overflow="error")
        except PromptTooLongError as e:
            raise PolicyError(f"field 'prompt': {e}") from e
        return {
            K.IMAGES: stack_canvases(frames)[None].to(dev),
            K.IMAGE_MASKS: torch.tensor([present], device=dev),
            K.TOKENS: tokens.to(dev),
            K.TOKEN_MASK: token_mask.to(dev),
            K.STATE: torch.from_numpy(np.where(mask, norm_state[0], 0.0).astype(np.float32))[None].to(
                dev, dt
            ),
            K.STATE_MASK: torch.from_numpy(mask.copy())[None].to(dev),
        }

    def __call__(self, images, prompt, state, mask, embodiment) -> np.ndarray:
        torch = self.torch
        with torch.inference_mode():
            batch = self.batch(images, prompt, state, mask, embodiment)
            noise = None
            if self.seed is not None:
                g = torch.Generator().manual_seed(self.seed)
                noise = torch.randn(1, self.horizon, self.action_dim, generator=g).to(self.model.device)
            out = self.model.sample_actions(batch, noise=noise, num_steps=self.num_steps)
        actions = out[0].float().cpu().numpy()
        return self.normalizer.unnormalize(actions, self.stats_embodiment(embodiment), ACTION_FEATURE)


def resolve_checkpoint(path) -> Path:
    path = Path(path)
    if not path.is_dir():
        raise CheckpointError(f"{path}: checkpoint directory not found")
    if not (path / "config.json").is_file() and (path / "checkpoints").is_dir():
        from innon.train.checkpoint import latest_checkpoint

        latest = latest_checkpoint(path / "checkpoints")
        if latest is None:
            raise CheckpointError(f"{path}/checkpoints: no complete checkpoint")
        path = latest
    for f in ("config.json", "model.safetensors"):
        if not (path / f).is_file():
            raise CheckpointError(
                f"{path}: no {f} (expected Human0.save_pretrained or a training checkpoint)"
            )
    return path


def load_model(path: Path, device: str = "cpu", weights: str = "auto"):
    """Human0 from ``save_pretrained`` output or a training checkpoint (EMA weights when present)."""
    from innon.model import Human0
    from innon.model.files import load_safetensors, read_config, read_json

    # unreadable files raise ModelFileError (a UserError): one line naming the file and the field
    meta = read_json(path / "config.json")
    ema = path / "ema.safetensors"
    use_ema = weights == "ema" or (weights == "auto" and ema.is_file())
    if "format" in meta and not use_ema:
        return Human0.from_pretrained(path, map_location=device)
    cfg = read_config(path / "config.json", meta)
    tokenizer = None
    if (path / "tokenizer.json").is_file():
        from innon.model import PromptTokenizer

        tokenizer = PromptTokenizer.from_dir(path, cfg.max_token_len)
    model = Human0(cfg, tokenizer=tokenizer)
    file = ema if use_ema else path / "model.safetensors"
    if not file.is_file():
        raise CheckpointError(f"{file}: weights file missing")
    state = load_safetensors(file, device=device)
    if use_ema and (path / "model.safetensors").is_file():
        # EMA tracks the trainable parameters only: frozen ones (a frozen vision tower, a fixed
        # position embedding) come from the model weights
        base = load_safetensors(path / "model.safetensors", device=device)
        state = {**{k: v for k, v in base.items() if k not in state}, **state}
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise CheckpointError(f"{file}: missing keys {missing[:5]}, unexpected keys {unexpected[:5]}")
    return model.to(device)


def load_normalizer(path: Path):
    from innon.datasets.normalize import NormalizeError, Normalizer

    for cand in (path / NORMALIZER_FILE, path.parent / NORMALIZER_FILE):
        if cand.is_file():
            try:
                norm = Normalizer.load(cand)
            except NormalizeError as e:  # names the file: a one-line error for `innon serve`
                raise CheckpointError(str(e)) from None
            for feat in (STATE_FEATURE, ACTION_FEATURE):
                if feat not in norm.features:
                    raise CheckpointError(f"{cand}: no statistics for {feat!r} (have {list(norm.features)})")
            return norm
    raise CheckpointError(f"{path}: no {NORMALIZER_FILE} in the checkpoint or beside it")


def served_robots(normalizer, embodiments: Sequence[str] | None, where: str) -> tuple[str, ...]:
    """The robots to serve: ``embodiments`` checked against the checkpoint's statistics and the
    built-in robots, or by default every built-in robot the checkpoint has statistics for."""
    from innon.robots import list_robots

    known, builtin = normalizer.embodiments, set(list_robots())
    if embodiments is None:
        return tuple(e for e in known if e in builtin)
    out = []
    for e in embodiments:
        if e == HUMAN and e in known:
            continue  # human is served whenever the checkpoint knows it
        if e not in known:
            raise ServeConfigError(
                f"embodiment {e!r}: {where} has no statistics for it; it knows {list(known)}"
            )
        if e not in builtin:
            raise ServeConfigError(
                f"embodiment {e!r}: not a built-in robot (innon robots list: {sorted(builtin)})"
            )
        out.append(e)
    return tuple(dict.fromkeys(out))


def check_finite(model, where) -> None:
    """Refuse weights with NaN or infinite values: such a model answers NaN (or garbage) to every
    request, which the server could only report one request at a time."""
    import torch

    with torch.no_grad():
        for name, t in model.state_dict().items():
            if t.is_floating_point() and not bool(torch.isfinite(t).all()):
                bad = int((~torch.isfinite(t)).sum())
                raise CheckpointError(
                    f"{where}: weights {name!r} hold {bad} non-finite values of {t.numel()}: the checkpoint "
                    "is corrupt, refusing to serve it"
                )


def load_policy(
    checkpoint_dir,
    *,
    device: str = "cpu",
    seed: int | None = None,
    num_steps: int | None = None,
    embodiments: Sequence[str] | None = None,
    assets=None,
    weights: str = "auto",
) -> Policy:
    """A servable :class:`Policy` from a checkpoint directory (see the module docstring).

    ``embodiments``: the robots clients may name (default: every robot the checkpoint has
    statistics for); each must be a built-in robot with statistics in the checkpoint, and all are
    loaded here (descriptions resolved before anything is served). ``human`` is served when the
    checkpoint has human statistics. Raises :class:`CheckpointError` / :class:`ServeConfigError`.
    """
    path = resolve_checkpoint(checkpoint_dir)
    normalizer = load_normalizer(path)
    # robots first: a missing description fails in seconds, not after loading a 3B model
    robots = RobotCache(served_robots(normalizer, embodiments, where=str(path)), assets=assets)
    model = load_model(path, device, weights)
    check_finite(model, path)
    cameras = ("head",)
    if (path / SERVE_FILE).is_file():
        cameras = tuple(json.loads((path / SERVE_FILE).read_text()).get("cameras", cameras))
    predictor = Human0Predictor(model, normalizer, cameras=cameras, num_steps=num_steps, seed=seed)
    return Policy(
        predictor,
        action_horizon=model.cfg.action_horizon,
        cameras=cameras,
        robots=robots,
        human=HUMAN in normalizer.embodiments,
        name=f"human0:{model.cfg.name}",
        extra_metadata={
            "checkpoint": str(path),
            "image_size": model.cfg.vision.image_size,
            "num_steps": num_steps or model.cfg.num_steps,
            "normalizer_embodiments": list(normalizer.embodiments),
        },
    )


def write_random_checkpoint(
    directory, config: str = "tiny", embodiments: Sequence[str] = ("human",), seed: int = 0
) -> Path:
    """A Human0 with random weights and plausible per-embodiment statistics, as a servable checkpoint.

    For wiring checks, tests and benchmarks (`innon serve` on it behaves like on a trained one).
    """
    import torch

    from innon.datasets.normalize import FeatureStats, Normalizer
    from innon.model import Human0, get_config

    directory = Path(directory)
    torch.manual_seed(seed)
    Human0(get_config(config)).save_pretrained(directory)
    rng = np.random.default_rng(seed)

    def stats() -> FeatureStats:
        mean = rng.normal(size=DIM) * 0.1
        std = np.abs(rng.normal(size=DIM)) * 0.1 + 0.05
        return FeatureStats(
            tuple(mean), tuple(std), tuple(mean - 2 * std), tuple(mean + 2 * std), (100,) * DIM
        )

    feats = {e: {STATE_FEATURE: stats(), ACTION_FEATURE: stats()} for e in embodiments}
    Normalizer(feats, mode="quantile").save(directory / NORMALIZER_FILE)
    return directory
