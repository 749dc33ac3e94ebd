"""What a client sends and what it gets back (see docs/SERVE.md for the table).

An observation is a msgpack map; nested maps are flattened with ``/`` so that both
``{"observation/state": x}`` and ``{"observation": {"state": x}}`` work. Keys:

- ``observation/images/head``: uint8 image, (H, W, 3) or (3, H, W) — required.
- ``observation/images/<camera>``: further uint8 cameras (optional; those the policy does not use
  are ignored, those it uses and that are absent are masked out).
- ``observation/state`` (59,) float and optional ``observation/state_mask`` (59,) bool, OR
  ``observation/joint_positions`` (nq,) float with ``embodiment`` (forward kinematics on the server).
- ``embodiment``: ``human`` or a robot name the server serves, required (the policy refuses a
  missing or unknown one, naming those it serves); with a robot the reply also carries the
  joint-target chunk.
- ``prompt``: the language instruction, required (openpi's key); ``instruction`` is an alias.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from innon.space.layout import DIM

IMAGE_PREFIX = "observation/images/"
HEAD_CAMERA = "head"
STATE = "observation/state"
STATE_MASK = "observation/state_mask"
JOINTS = "observation/joint_positions"
EMBODIMENT = "embodiment"
PROMPT = "prompt"
KNOWN_KEYS = (STATE, STATE_MASK, JOINTS, EMBODIMENT, PROMPT, "instruction")


class RequestError(ValueError):
    """A request the server refuses; the message names the offending field."""

    def __init__(self, field: str, problem: str):
        super().__init__(f"field '{field}': {problem}")
        self.field = field
        self.problem = problem


class PolicyError(ValueError):
    """A well-formed request the policy cannot answer (unknown embodiment, wrong joint count...)."""


@dataclass(frozen=True)
class RequestLimits:
    max_image_side: int = 2048
    max_cameras: int = 8
    max_joints: int = 256
    max_prompt_chars: int = 2000
    max_keys: int = 64
    # |value| bound for states (m, 6D entries) and joints (rad, m): finite but absurd values (3e38)
    # overflow in normalisation and kinematics and would come back as internal errors
    max_abs_value: float = 1e4


@dataclass
class Request:
    """A validated observation, ready for the policy."""

    images: dict[str, np.ndarray]  # camera -> (H, W, 3) uint8
    prompt: str
    embodiment: str | None = None
    state: np.ndarray | None = None  # (59,) float32
    state_mask: np.ndarray | None = None  # (59,) bool
    joint_positions: np.ndarray | None = None  # (nq,) float64
    extra: dict = field(default_factory=dict)


def flatten(obs: dict, prefix: str = "", depth: int = 0) -> dict:
    if depth > 4:
        raise RequestError(prefix.rstrip("/"), "maps nested more than 4 levels deep")
    out = {}
    for k, v in obs.items():
        if isinstance(k, bytes):
            k = k.decode("utf-8", errors="replace")
        if not isinstance(k, str):
            raise RequestError(repr(k), "keys must be strings")
        key = prefix + k
        if isinstance(v, dict):
            out.update(flatten(v, key + "/", depth + 1))
        else:
            out[key] = v
    return out


def _image(key: str, v, limits: RequestLimits) -> np.ndarray:
    if not isinstance(v, np.ndarray):
        raise RequestError(key, f"expected a uint8 image array, got {type(v).__name__}")
    if v.dtype != np.uint8:
        raise RequestError(
            key, f"expected dtype uint8, got {v.dtype} (convert with openpi's convert_to_uint8)"
        )
    if v.ndim != 3 or 3 not in (v.shape[0], v.shape[-1]):
        raise RequestError(key, f"expected shape (H, W, 3) or (3, H, W), got {v.shape}")
    if v.shape[-1] != 3:
        v = np.moveaxis(v, 0, -1)
    h, w = v.shape[:2]
    if not (1 <= h <= limits.max_image_side and 1 <= w <= limits.max_image_side):
        raise RequestError(key, f"image size {h}x{w} outside 1..{limits.max_image_side}")
    return v


def _vector(key: str, v, n: int | None, max_n: int = DIM, max_abs: float = np.inf) -> np.ndarray:
    if isinstance(v, list | tuple) and all(type(x) in (int, float) for x in v):
        v = np.asarray(v, dtype=np.float64)
    if not isinstance(v, np.ndarray) or v.dtype.kind not in "iuf":
        raise RequestError(key, f"expected a numeric array, got {type(v).__name__}")
    if v.ndim == 2 and v.shape[0] == 1:  # a batch of one is fine
        v = v[0]
    if v.ndim != 1 or (n is not None and v.shape[0] != n) or v.shape[0] > max_n or v.shape[0] == 0:
        want = f"({n},)" if n is not None else f"(nq,) with nq <= {max_n}"
        raise RequestError(key, f"expected shape {want}, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise RequestError(key, "contains NaN or infinite values")
    big = np.abs(v.astype(np.float64)) > max_abs
    if np.any(big):
        i = int(np.flatnonzero(big)[0])
        raise RequestError(key, f"value {float(v[i]):.3g} at index {i} is outside ±{max_abs:g}")
    return v


def parse_request(obs, limits: RequestLimits = RequestLimits()) -> Request:
    """Validate one decoded observation; raises :class:`RequestError` naming the field."""
    if not isinstance(obs, dict):
        raise RequestError("<message>", f"expected a map of observation fields, got {type(obs).__name__}")
    if len(obs) > limits.max_keys:
        raise RequestError("<message>", f"{len(obs)} keys, at most {limits.max_keys} allowed")
    flat = flatten(obs)
    if len(flat) > limits.max_keys:
        raise RequestError(
            "<message>", f"{len(flat)} fields after flattening, at most {limits.max_keys} allowed"
        )
    images = {}
    for key, v in flat.items():
        if key.startswith(IMAGE_PREFIX):
            name = key[len(IMAGE_PREFIX) :]
            if not name or "/" in name:
                raise RequestError(key, "camera names are single words, e.g. observation/images/head")
            images[name] = _image(key, v, limits)
    if HEAD_CAMERA not in images:
        raise RequestError(IMAGE_PREFIX + HEAD_CAMERA, "missing: the head camera image is required")
    if len(images) > limits.max_cameras:
        raise RequestError(IMAGE_PREFIX + "*", f"{len(images)} cameras, at most {limits.max_cameras}")

    if PROMPT not in flat and "instruction" not in flat:
        raise RequestError(PROMPT, "missing: send the language instruction (may be empty)")
    prompt = flat.get(PROMPT, flat.get("instruction"))
    if isinstance(prompt, bytes):
        prompt = prompt.decode("utf-8", errors="replace")
    if not isinstance(prompt, str):
        raise RequestError(PROMPT, f"expected a string, got {type(prompt).__name__}")
    if len(prompt) > limits.max_prompt_chars:
        raise RequestError(PROMPT, f"{len(prompt)} characters, at most {limits.max_prompt_chars}")

    embodiment = flat.get(EMBODIMENT)
    if embodiment is not None and not isinstance(embodiment, str):
        raise RequestError(EMBODIMENT, f"expected a robot name string, got {type(embodiment).__name__}")

    state = mask = joints = None
    if STATE in flat:
        state = _vector(STATE, flat[STATE], DIM, DIM, limits.max_abs_value).astype(np.float32)
        if STATE_MASK in flat:
            m = flat[STATE_MASK]
            if not isinstance(m, np.ndarray) or m.dtype != np.bool_ or m.reshape(-1).shape != (DIM,):
                got = f"{m.dtype} {m.shape}" if isinstance(m, np.ndarray) else type(m).__name__
                raise RequestError(STATE_MASK, f"expected a bool array of shape ({DIM},), got {got}")
            mask = m.reshape(-1).copy()
        else:
            mask = np.ones(DIM, dtype=bool)
    elif STATE_MASK in flat:
        raise RequestError(STATE_MASK, f"given without {STATE}")
    if JOINTS in flat:
        joints = _vector(JOINTS, flat[JOINTS], None, limits.max_joints, limits.max_abs_value).astype(
            np.float64
        )
        if not embodiment:
            raise RequestError(EMBODIMENT, f"required with {JOINTS} (which robot are these joints of?)")
    if state is None and joints is None:
        raise RequestError(STATE, f"missing: send {STATE} (59) or {JOINTS} with {EMBODIMENT}")
    extra = {k: v for k, v in flat.items() if not k.startswith(IMAGE_PREFIX) and k not in KNOWN_KEYS}
    return Request(images, prompt, embodiment, state, mask, joints, extra)
