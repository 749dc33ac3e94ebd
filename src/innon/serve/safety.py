"""Safety limits on joint targets, applied LAST, just before a command goes to the robot.

Per step, in this order, relative to the previous command (initialised from the measured
posture, itself clipped into the limits):
1. non-finite targets (NaN, inf) are replaced by the previous command (hold the joint);
2. the step is clipped to ``velocity_scale * velocity_limit * dt`` per joint, and on the first
   step of a new chunk (a replan) additionally to ``max_replan_jump``;
3. the result is clipped into ``[lower + margin, upper - margin]``.
Step 3 cannot undo step 2: clipping into a box that holds the previous command never moves a
point further from it. So every command is within the joint limits and within the velocity limit
of the one before, whatever the policy sends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SafetyConfig:
    velocity_scale: float = 1.0
    max_replan_jump: float = 0.05  # rad (or m for prismatic joints) per joint, first step of a chunk
    limit_margin: float = 0.0
    default_velocity: float = 1.0  # rad/s where the description gives none (0, inf or NaN)

    def __post_init__(self):
        if not 0 < self.velocity_scale <= 1:
            raise ValueError(f"velocity_scale must be in (0, 1], got {self.velocity_scale}")
        if not self.max_replan_jump > 0:
            raise ValueError(f"max_replan_jump must be > 0, got {self.max_replan_jump}")


@dataclass
class SafetyCounts:
    steps: int = 0
    nonfinite: int = 0  # joint-steps held because the target was NaN/inf
    velocity_clipped: int = 0
    jump_clipped: int = 0
    limit_clipped: int = 0


class SafetyFilter:
    def __init__(self, lower, upper, velocity_limit, dt: float, config: SafetyConfig = SafetyConfig()):
        self.lower = np.asarray(lower, np.float64) + config.limit_margin
        self.upper = np.asarray(upper, np.float64) - config.limit_margin
        if self.lower.shape != self.upper.shape or np.any(self.lower > self.upper):
            raise ValueError("joint limits (with margin) are empty or mis-shaped")
        vel = np.asarray(velocity_limit, np.float64)
        vel = np.where(np.isfinite(vel) & (vel > 0), vel, config.default_velocity)
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.dt = float(dt)
        self.config = config
        self.max_step = config.velocity_scale * vel * dt
        self.counts = SafetyCounts()
        self.last: np.ndarray | None = None

    def reset(self, q_measured) -> np.ndarray:
        q = np.asarray(q_measured, np.float64)
        q = np.where(np.isfinite(q), q, (self.lower + self.upper) / 2)
        self.last = np.clip(q, self.lower, self.upper)
        return self.last.copy()

    def __call__(self, target, replanned: bool = False) -> np.ndarray:
        if self.last is None:
            raise RuntimeError("call reset(q_measured) before the first command")
        target = np.asarray(target, np.float64)
        if target.shape != self.last.shape:
            raise ValueError(f"joint target shape {target.shape} != {self.last.shape}")
        finite = np.isfinite(target)
        target = np.where(finite, target, self.last)
        bound = self.max_step
        if replanned:
            bound = np.minimum(bound, self.config.max_replan_jump)
        delta = target - self.last
        clipped = np.clip(delta, -bound, bound)
        q = np.clip(self.last + clipped, self.lower, self.upper)
        c = self.counts
        c.steps += 1
        c.nonfinite += int((~finite).sum())
        over = np.abs(delta) > bound
        if replanned:
            c.jump_clipped += int((over & (np.abs(delta) <= self.max_step)).sum())
            c.velocity_clipped += int((np.abs(delta) > self.max_step).sum())
        else:
            c.velocity_clipped += int(over.sum())
        c.limit_clipped += int((q != self.last + clipped).sum())
        self.last = q
        return q.copy()
