"""The served policy: a validated observation in, a human-centric action chunk (and joints) out.

``Policy`` does the embodiment work around any *predictor* — a callable
``predict(images, prompt, state, state_mask, embodiment) -> (H, 59)`` that returns de-normalised
human-centric actions (``Human0Predictor`` wraps a Human0 checkpoint): forward kinematics when
the client sends joint positions, the robot's ``inverse`` for the joint-target chunk when it
names an embodiment, and checks that what leaves the server is finite and well shaped.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Sequence

import numpy as np

from innon.errors import UserError
from innon.space.layout import DIM

from .protocol import JOINTS, STATE, PolicyError, Request

HUMAN = "human"
_NAME = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,63}$")

Predictor = Callable[[dict[str, np.ndarray], str, np.ndarray, np.ndarray, str], np.ndarray]


class ServeConfigError(UserError, ValueError):
    """The server cannot start as configured (a flag, a robot, the checkpoint's embodiments)."""


class RobotCache:
    """The robots the server retargets to, every one loaded when the cache is made (at startup).

    A request only looks a robot up: a missing description is found (or downloaded) before the
    server listens, never inside a request while the model lock is held. Names only, never paths.
    """

    def __init__(self, names: Sequence[str] = (), assets=None, loader=None):
        if loader is None:
            from innon.robots import load_robot as loader
        self._robots: dict = {}
        for name in names:
            if not isinstance(name, str) or not _NAME.match(name):
                raise ServeConfigError(
                    f"robot name {name!r}: expected a built-in robot name (innon robots list)"
                )
            if name in self._robots:
                continue
            try:
                self._robots[name] = loader(name, assets=assets) if assets else loader(name)
            except (FileNotFoundError, ValueError) as e:  # no description, unknown robot, bad config
                raise ServeConfigError(f"robot {name!r}: {e}") from e

    def names(self) -> tuple[str, ...]:
        return tuple(self._robots)

    def get(self, name: str):
        robot = self._robots.get(name)
        if robot is None:
            raise PolicyError(
                f"field 'embodiment': unknown robot {name[:64]!r}; this server knows {list(self.names())}"
            )
        return robot


class Policy:
    """Wraps a predictor with forward kinematics and retargeting; see the module docstring."""

    def __init__(
        self,
        predict: Predictor,
        *,
        action_horizon: int,
        cameras: Sequence[str] = ("head",),
        robots: RobotCache | None = None,
        human: bool = True,
        name: str = "policy",
        extra_metadata: dict | None = None,
    ):
        self.predict = predict
        self.action_horizon = int(action_horizon)
        self.cameras = tuple(cameras)
        self.robots = robots or RobotCache()
        # what a request may name: human (when the predictor has human statistics) and the robots
        self.embodiments: tuple[str, ...] = ((HUMAN,) if human else ()) + self.robots.names()
        if not self.embodiments:
            raise ServeConfigError("a policy must serve at least one embodiment")
        self.metadata = {
            "server": "innon",
            "policy": name,
            "action_horizon": self.action_horizon,
            "action_dim": DIM,
            "state_dim": DIM,
            "action_space": "human-centric v1 (docs/SPACE.md)",
            "cameras": list(self.cameras),
            "embodiments": list(self.embodiments),
            **(extra_metadata or {}),
        }

    def infer(self, request: Request) -> dict:
        timing: dict[str, float] = {}
        embodiment = request.embodiment
        # no default: statistics and retargeting of the wrong embodiment give a plausible but wrong
        # answer, so the client must say which one it is
        if embodiment is None:
            raise PolicyError(f"field 'embodiment': missing; this server serves {list(self.embodiments)}")
        if embodiment not in self.embodiments:
            raise PolicyError(
                f"field 'embodiment': unknown embodiment {embodiment[:64]!r}; this server serves "
                f"{list(self.embodiments)}"
            )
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
            # in the episode world, as every training episode is (converters and innon.evaluation
            # record FK with episode_world=True): the head at the origin, yaw removed, pitch kept.
            # In the base frame the head sits ~0.4-0.7 m up, far outside the trained state
            # distribution. Anchoring this one frame is exact for robots whose head is fixed to
            # the base (every configured robot: necks are held); a moving-head client sends
            # `observation/state` in its own episode world instead.
            hc, m = robot.forward(q[None], episode_world=True)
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
