"""Safety limits on joint targets, applied LAST, just before a command goes to the robot.

Per step, in this order, relative to the previous command (initialised from the measured
posture, itself clipped into the limits), with v the command's velocity (change per step / dt):
1. non-finite targets (NaN, inf) are replaced by the previous command (the joint decelerates and
   holds);
2. v is clipped to the acceleration window ``v_prev +- max_accel * dt`` (so the command never
   reverses bang-bang, which makes PD-tracked joints overshoot), then to the safety window:
   ``|v| <= velocity_scale * velocity_limit``, on the first step of a new chunk (a replan)
   ``|v| * dt <= max_replan_jump``, and towards a limit ``|v| <= sqrt(2 * max_accel * distance)``
   (the joint can still brake before the limit). Where the windows disagree the safety window
   wins;
3. the result is clipped into ``[lower + margin, upper - margin]`` (margin <= range / 4); a joint
   that starts inside the margin is never snapped into the box (that would be a jump), it just may
   not move further towards its limit.
Step 3 cannot undo step 2's speed bound: clipping into a box that holds the previous command
never moves a point further from it. So every command is within the joint limits and within the
velocity limit of the one before, whatever the policy sends.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SafetyConfig:
    # Below 1 and above 0 so that a PD-tracked joint's overshoot stays inside the real limits.
    velocity_scale: float = 0.8
    max_replan_jump: float = 0.05  # rad (or m for prismatic joints) per joint, first step of a chunk
    limit_margin: float = 0.05  # rad (m) kept clear of each limit (at most a quarter of the range)
    default_velocity: float = 1.0  # rad/s where the description gives none (0, inf or NaN)
    max_accel: float = 6.0  # rad/s^2 (m/s^2): command acceleration, and the braking budget at limits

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
        lower, upper = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
        if lower.shape != upper.shape or np.any(lower > upper):
            raise ValueError("joint limits are empty or mis-shaped")
        # the margin never takes more than a quarter of a joint's range
        margin = np.minimum(
            config.limit_margin, 0.25 * np.where(np.isfinite(upper - lower), upper - lower, np.inf)
        )
        self.hard_lower, self.hard_upper = lower, upper
        self.lower, self.upper = lower + margin, upper - margin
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
        # the hard limits, not the margined ones: snapping into the margin would be a jump
        self.last = np.clip(q, self.hard_lower, self.hard_upper)
        self.velocity = np.zeros_like(self.last)
        return self.last.copy()

    def __call__(self, target, replanned: bool = False) -> np.ndarray:
        if self.last is None:
            raise RuntimeError("call reset(q_measured) before the first command")
        target = np.asarray(target, np.float64)
        if target.shape != self.last.shape:
            raise ValueError(f"joint target shape {target.shape} != {self.last.shape}")
        dt, cfg = self.dt, self.config
        finite = np.isfinite(target)
        target = np.where(finite, target, self.last)
        with np.errstate(over="ignore"):  # a 1e300 target becomes an infinite wish, clipped below
            v_want = (target - self.last) / dt
        dv = cfg.max_accel * dt
        v = np.clip(v_want, self.velocity - dv, self.velocity + dv)
        vmax = self.max_step / dt
        if replanned:
            vmax = np.minimum(vmax, cfg.max_replan_jump / dt)
        # a joint inside the margin (only possible from the start posture) may not go further out
        lo, hi = np.minimum(self.lower, self.last), np.maximum(self.upper, self.last)
        up = np.sqrt(2 * cfg.max_accel * (hi - self.last))
        down = np.sqrt(2 * cfg.max_accel * (self.last - lo))
        v = np.clip(v, -np.minimum(vmax, down), np.minimum(vmax, up))
        q = np.clip(self.last + v * dt, lo, hi)
        c = self.counts
        c.steps += 1
        c.nonfinite += int((~finite).sum())
        slow = np.abs(v_want) > self.max_step / dt
        c.velocity_clipped += int(slow.sum())
        if replanned:
            c.jump_clipped += int(((np.abs(v_want) * dt > cfg.max_replan_jump) & ~slow).sum())
        c.limit_clipped += int(((target < self.lower) | (target > self.upper)).sum())
        self.velocity = (q - self.last) / dt
        self.last = q
        return q.copy()
