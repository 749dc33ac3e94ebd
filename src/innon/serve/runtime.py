"""The deployment runtime: a control loop that turns policy chunks into safe joint targets.

Per control tick t (at the robot's rate, ``robot.step()`` keeps the clock):

1. read the joint positions (and, every ``image_every`` ticks, the cameras);
2. when the broker asks (every ``replan_every`` ticks, or when the chunk runs out), send an
   observation — the cameras (head and any others), raw joint positions + embodiment name (the server runs forward
   kinematics), instruction — to the policy and take its joint-target chunk (the server's
   retargeting; a reply with human-centric actions only is retargeted here with the robot's
   ``inverse``). A failed or malformed reply holds the current command;
3. the broker picks the target for t (optionally temporally ensembled);
4. the safety filter is applied LAST (hold on NaN, velocity and replan-jump clip, joint limits);
5. the command goes to the robot, which steps to the next tick.

Every tick is recorded: the measured posture and the command, as human-centric state and action
(forward kinematics of the measured and the commanded joints, as robot data is converted for
training), the head image and the timestamps; ``save`` writes them as a unified (LeRobot v3)
episode plus ``joints.npz`` with the raw joint log.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from innon.atomic import atomic_target

from .broker import BrokerConfig, ChunkBroker
from .protocol import EMBODIMENT, IMAGE_PREFIX, JOINTS, PROMPT, parse_request
from .safety import SafetyConfig, SafetyFilter

log = logging.getLogger("innon.serve.runtime")
NO_INSTRUCTION = "(no instruction)"


class PolicyClient(Protocol):
    def infer(self, obs: dict) -> dict: ...


class LocalClient:
    """An in-process policy behind the same observation dict as the websocket client."""

    def __init__(self, policy):
        self.policy = policy

    def infer(self, obs: dict) -> dict:
        return self.policy.infer(parse_request(obs))


@dataclass(frozen=True)
class RuntimeConfig:
    seconds: float = 5.0
    prompt: str = ""
    broker: BrokerConfig = BrokerConfig()
    safety: SafetyConfig = SafetyConfig()
    image_every: int = 1  # render/read cameras every n ticks (software rendering is slow); repeat between


@dataclass
class Recording:
    """What happened, one row per control tick."""

    joint_names: tuple[str, ...]
    dt: float
    q: list = field(default_factory=list)  # measured before the command
    dq: list = field(default_factory=list)
    target: list = field(default_factory=list)  # the broker's target (before safety)
    command: list = field(default_factory=list)  # what was sent
    replanned: list = field(default_factory=list)
    times: list = field(default_factory=list)
    images: list = field(default_factory=list)
    policy_errors: list = field(default_factory=list)
    latency_ms: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "q": np.asarray(self.q),
            "dq": np.asarray(self.dq),
            "target": np.asarray(self.target),
            "command": np.asarray(self.command),
            "replanned": np.asarray(self.replanned, bool),
            "time": np.asarray(self.times),
            "joint_names": np.asarray(self.joint_names),
            "latency_ms": np.asarray(self.latency_ms),
        }


class Runtime:
    """Drive ``robot`` (an ``innon.sim.interface.RobotInterface``) with ``client``'s chunks.

    ``kinematics`` is the ``innon.robots`` robot of the same embodiment: its name goes to the
    server, its limits bound the commands, its ``forward`` records the human-centric space.
    """

    def __init__(self, robot, kinematics, client: PolicyClient, config: RuntimeConfig = RuntimeConfig()):
        self.robot = robot
        self.kin = kinematics
        self.client = client
        self.config = config
        names = tuple(robot.joint_names)
        if set(names) != set(kinematics.joint_names):
            raise ValueError(f"robot joints {names} differ from {kinematics.name}'s {kinematics.joint_names}")
        # the robot interface's joint order -> the kinematics' order
        self._to_kin = np.array([names.index(n) for n in kinematics.joint_names])
        self._to_robot = np.argsort(self._to_kin)
        self.dt = 1.0 / float(robot.control_rate)
        self.broker = ChunkBroker(config.broker)
        self.safety = SafetyFilter(
            kinematics.lower, kinematics.upper, kinematics.velocity_limit, self.dt, config.safety
        )
        self.recording = Recording(tuple(kinematics.joint_names), self.dt)

    def _plan(self, step: int, q: np.ndarray, images: dict[str, np.ndarray]) -> None:
        obs = {
            **{IMAGE_PREFIX + name: img for name, img in images.items()},
            JOINTS: q.astype(np.float64),
            EMBODIMENT: self.kin.name,
            PROMPT: self.config.prompt,
        }
        t0 = time.perf_counter()
        try:
            reply = self.client.infer(obs)
            chunk = reply.get("joint_actions") if isinstance(reply, dict) else None
            if chunk is None and isinstance(reply, dict) and "actions" in reply:
                hc = np.asarray(reply["actions"], np.float64)
                mask = np.asarray(reply.get("action_mask", np.ones(hc.shape[-1], bool)), bool)
                chunk = self.kin.inverse(hc, np.broadcast_to(mask, hc.shape), q_init=q)
            chunk = np.asarray(chunk, np.float64)
            if chunk.ndim != 2 or chunk.shape[1] != len(q) or len(chunk) == 0:
                raise ValueError(f"joint chunk of shape {chunk.shape}, expected (H, {len(q)})")
        except Exception as e:  # the robot must keep running safely whatever the policy does
            log.warning("step %d: policy failed (%s: %s); holding", step, type(e).__name__, e)
            self.recording.policy_errors.append((step, f"{type(e).__name__}: {e}"))
            # hold the current command until the next planned replan
            chunk = np.repeat(
                np.asarray(self.safety.last, np.float64)[None], self.config.broker.replan_every, 0
            )
        self.recording.latency_ms.append((time.perf_counter() - t0) * 1000)
        self.broker.add(step, chunk)

    def run(self, steps: int | None = None, on_step=None) -> Recording:
        steps = int(round(self.config.seconds / self.dt)) if steps is None else int(steps)
        rec = self.recording
        q = np.asarray(self.robot.read_joint_positions(), np.float64)[self._to_kin]
        self.safety.reset(q)
        self.broker.reset()
        images = None
        for step in range(steps):
            q = np.asarray(self.robot.read_joint_positions(), np.float64)[self._to_kin]
            dq = np.asarray(self.robot.read_joint_velocities(), np.float64)[self._to_kin]
            if images is None or step % self.config.image_every == 0:
                images = self.robot.get_images()
            if self.broker.needs_plan(step):
                self._plan(step, q, images)
            target, replanned = self.broker.action(step)
            command = self.safety(target, replanned)  # LAST: nothing alters the command after this
            self.robot.send_joint_targets(command[self._to_robot])
            rec.q.append(q)
            rec.dq.append(dq)
            rec.target.append(target)
            rec.command.append(command)
            rec.replanned.append(replanned)
            rec.times.append(step * self.dt)
            rec.images.append(images["head"])
            self.robot.step()
            if on_step is not None:
                on_step(step, q, command)
        return rec

    def episode(self, source: str = "innon run", original_file: str = ""):
        """The recording as a unified-dataset episode (``innon.datasets.lerobot.EpisodeData``)."""
        from innon.datasets.lerobot import HEAD_IMAGE, KEYPOINT_DIM, EpisodeData

        a = self.recording.arrays()
        # the episode world, like every dataset episode and like the state the server computes
        state, state_mask = self.kin.forward(a["q"], episode_world=True)
        action, action_mask = self.kin.forward(a["command"], episode_world=True)
        T = len(a["q"])
        return EpisodeData(
            state=np.asarray(state, np.float32),
            state_mask=np.asarray(state_mask, bool),
            action=np.asarray(action, np.float32),
            action_mask=np.asarray(action_mask, bool),
            keypoints_2d=np.full((T, KEYPOINT_DIM), np.nan, np.float32),
            timestamps=a["time"].astype(np.float64),
            images={HEAD_IMAGE: np.stack(self.recording.images).astype(np.uint8)},
            task=self.config.prompt or NO_INSTRUCTION,  # the dataset requires a non-empty task
            embodiment=self.kin.name,
            source=source,
            original_file=original_file,
        )

    def save(self, out_dir, original_file: str = "", source: str = "innon run") -> Path:
        """Append the episode to the unified dataset ``out_dir`` and write the raw joint log
        (``joints/episode_XXXXXX.npz``, which `innon dataset view --rerun` poses the robot by)."""
        from innon.datasets.lerobot import LeRobotWriter

        out = Path(out_dir)
        ep = self.episode(source=source, original_file=original_file)
        with LeRobotWriter(out, fps=1.0 / self.dt, robot_type=self.kin.name) as w:
            index = w.add_episode(ep)
        log_path = out / "joints" / f"episode_{index:06d}.npz"
        # a file object: np.savez would add ".npz" to a temporary's name
        with atomic_target(log_path) as tmp, open(tmp, "wb") as f:
            np.savez(f, **self.recording.arrays(), **_safety_counts(self.safety))
        return out


def _safety_counts(f: SafetyFilter) -> dict[str, Any]:
    c = f.counts
    return {
        f"safety_{k}": np.asarray(getattr(c, k))
        for k in ("steps", "nonfinite", "velocity_clipped", "jump_clipped", "limit_clipped")
    }
