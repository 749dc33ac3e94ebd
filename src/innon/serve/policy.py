"""The served policy: a validated observation in, a human-centric action chunk (and joints) out.

``Policy`` does the embodiment work around any *predictor* — a callable
``predict(images, prompt, state, state_mask, embodiment) -> (H, 59)`` that returns de-normalised
human-centric actions (``Human0Predictor`` wraps a Human0 checkpoint): forward kinematics when
the client sends joint positions, the robot's ``inverse`` for the joint-target chunk when it
names an embodiment, and checks that what leaves the server is finite and well shaped.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from innon.space.layout import DIM

from .protocol import JOINTS, STATE, PolicyError, Request

HUMAN = "human"
_NAME = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,63}$")

Predictor = Callable[[dict[str, np.ndarray], str, np.ndarray, np.ndarray, str], np.ndarray]


class RobotCache:
    """Robots the server may retarget to, loaded once on first use (names only, never paths)."""

    def __init__(self, allowed: Sequence[str] | None = None, assets=None, loader=None):
        self.allowed = tuple(allowed) if allowed is not None else None
        self.assets = assets
        self._loader = loader
        self._robots: dict = {}
        self._lock = threading.Lock()

    def names(self) -> tuple[str, ...]:
        if self.allowed is not None:
            return self.allowed
        try:
            from innon.robots import list_robots

            return tuple(list_robots())
        except ImportError:
            return ()

    def get(self, name: str):
        if not _NAME.match(name) or name not in self.names():
            raise PolicyError(
                f"field 'embodiment': unknown robot {name!r}; this server knows {list(self.names())}"
            )
        with self._lock:
            if name not in self._robots:
                loader = self._loader
                if loader is None:
                    from innon.robots import load_robot as loader
                self._robots[name] = loader(name, assets=self.assets) if self.assets else loader(name)
            return self._robots[name]


class Policy:
    """Wraps a predictor with forward kinematics and retargeting; see the module docstring."""

    def __init__(
        self,
        predict: Predictor,
        *,
        action_horizon: int,
        cameras: Sequence[str] = ("head",),
        robots: RobotCache | None = None,
        name: str = "policy",
        extra_metadata: dict | None = None,
    ):
        self.predict = predict
        self.action_horizon = int(action_horizon)
        self.cameras = tuple(cameras)
        self.robots = robots or RobotCache()
        self.metadata = {
            "server": "innon",
            "policy": name,
            "action_horizon": self.action_horizon,
            "action_dim": DIM,
            "state_dim": DIM,
            "action_space": "human-centric v1 (docs/SPACE.md)",
            "cameras": list(self.cameras),
            "embodiments": [HUMAN, *self.robots.names()],
            **(extra_metadata or {}),
        }

    def infer(self, request: Request) -> dict:
        timing: dict[str, float] = {}
        embodiment = request.embodiment or HUMAN
        robot = None if embodiment == HUMAN else self.robots.get(embodiment)
        if robot is None and request.joint_positions is not None:
            raise PolicyError(
                f"field '{JOINTS}': joint positions need a robot embodiment, got {embodiment!r}"
            )
        q = None
        if robot is not None and request.joint_positions is not None:
            q = request.joint_positions
            nq = len(robot.joint_names)
            if q.shape != (nq,):
                raise PolicyError(f"field '{JOINTS}': {embodiment} has {nq} joints, got shape {q.shape}")
        if request.state is not None:
            state, mask = request.state, request.state_mask
        else:
            t = time.perf_counter()
            hc, m = robot.forward(q[None])
            state, mask = np.asarray(hc[0], np.float32), np.asarray(m[0], bool)
            timing["fk_ms"] = (time.perf_counter() - t) * 1000
        if not np.all(np.isfinite(state[mask])):
            raise PolicyError(f"field '{STATE}': non-finite values in valid slots")

        t = time.perf_counter()
        actions = np.asarray(
            self.predict(request.images, request.prompt, state, mask, embodiment), np.float32
        )
        timing["model_ms"] = (time.perf_counter() - t) * 1000
        if actions.shape != (self.action_horizon, DIM) or not np.all(np.isfinite(actions)):
            raise RuntimeError(f"predictor returned {actions.shape} (finite={np.isfinite(actions).all()})")
        reply = {
            "actions": actions,
            "action_mask": mask.copy(),
            "state": state,
            "state_mask": mask,
            "embodiment": embodiment,
        }
        if robot is not None:
            t = time.perf_counter()
            q_init = q if q is not None else np.asarray(robot.nominal_q, np.float64)
            joints = robot.inverse(actions, np.broadcast_to(mask, actions.shape), q_init=q_init)
            joints = np.asarray(joints[0] if isinstance(joints, tuple) else joints, np.float32)
            timing["ik_ms"] = (time.perf_counter() - t) * 1000
            reply["joint_actions"] = joints
            reply["joint_names"] = list(robot.joint_names)
        reply["policy_timing"] = timing
        return reply
