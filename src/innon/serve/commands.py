"""`innon serve` and `innon run`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from innon.cli import arg, command


def _split(names: str) -> tuple[str, ...] | None:
    return tuple(n for n in names.split(",") if n) if names else None


@command("serve")
@dataclass(frozen=True)
class Serve:
    """Serve a Human0 checkpoint over websockets with openpi's protocol (openpi clients work unchanged).

    Observations: observation/images/head (uint8 HxWx3), observation/state (59) [+ state_mask] or
    observation/joint_positions + embodiment, prompt. Replies: actions (H, 59) in the human-centric
    space, joint_actions (H, nq) when an embodiment is named, server_timing. GET /healthz -> OK.
    """

    checkpoint: Path = arg(help="checkpoint directory (or a training run directory)", positional=True)
    port: int = arg(8000, help="TCP port (0: any free port)", min=0, max=65535)
    host: str = arg("127.0.0.1", help="address to listen on (0.0.0.0 exposes it to the network)")
    embodiments: str = arg(
        "",
        help="comma-separated robots clients may name (default: every robot the checkpoint has statistics for)",
    )
    assets: str = arg("", help="folder of official robot descriptions")
    device: str = arg("cpu", help="torch device")
    seed: int = arg(-1, help="fixed flow-matching noise seed for reproducible replies (-1: random)")
    num_steps: int | None = arg(None, help="Euler steps (default: the model config's)", min=1)
    max_message_mb: float = arg(32.0, help="largest accepted message (MiB)", above=0.0)
    max_connections: int = arg(16, help="most open connections (more get HTTP 503)", min=1)
    max_inflight_mb: float = arg(
        64.0, help="most message bytes decoded or waiting for the model (MiB)", above=0.0
    )
    allow_origins: str = arg(
        "",
        help="comma-separated browser origins allowed to connect (default: none; non-browser clients always)",
    )

    def run(self) -> int:
        import asyncio
        import logging

        from innon.errors import UserError

        from .checkpoint import load_policy
        from .server import PolicyServer, ServerConfig, limit_heap_retention

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
        try:  # every limit is checked before the (slow) model load
            config = ServerConfig(
                host=self.host,
                port=self.port,
                max_message_bytes=int(self.max_message_mb * 2**20),
                max_connections=self.max_connections,
                max_inflight_bytes=int(self.max_inflight_mb * 2**20),
                allowed_origins=_split(self.allow_origins) or (),
            )
        except ValueError as e:
            raise UserError(str(e)) from None
        limit_heap_retention()
        # robots are loaded (descriptions resolved) here, before the server listens
        policy = load_policy(
            self.checkpoint,
            device=self.device,
            seed=None if self.seed < 0 else self.seed,
            num_steps=self.num_steps,
            embodiments=_split(self.embodiments),
            assets=self.assets or None,
        )
        server = PolicyServer(policy, config)
        name = policy.metadata["policy"]

        def ready(port: int) -> None:
            print(f"innon serve: {name} on ws://{self.host}:{port} (GET /healthz)", flush=True)

        try:
            asyncio.run(server.serve(on_ready=ready))
        except KeyboardInterrupt:
            pass
        return 0


@command("run")
@dataclass(frozen=True)
class Run:
    """Drive a robot with a policy: replan every k steps, retarget, apply safety limits, record.

    --env sim simulates the robot in MuJoCo. Without --server the checkpoint is loaded in-process;
    with --server ws://HOST:PORT an `innon serve` (or any openpi-protocol server) is used and
    CHECKPOINT is only recorded as the episode's origin. The episode is appended to the unified
    dataset --out (LeRobot v3) with the raw joint log in --out/joints/.
    """

    checkpoint: str = arg(
        help="checkpoint directory (ignored with --server except for the record)", positional=True
    )
    robot: str = arg(help="robot name (innon robots list), e.g. innon_humanoid")
    env: Literal["sim"] = arg("sim", help="where the robot is: sim = MuJoCo")
    server: str = arg("", help="policy server URL, e.g. ws://127.0.0.1:8000 (default: in-process)")
    seconds: float = arg(5.0, help="how long to run (robot time)", above=0.0)
    prompt: str = arg("", help="language instruction")
    out: Path = arg(Path("runs/deploy"), help="unified dataset to append the episode to")
    replan_every: int = arg(10, help="ask the policy every k control steps", min=1)
    ensemble: bool = arg(False, help="temporal ensembling of overlapping chunks (use with small k)")
    ensemble_decay: float = arg(0.1, help="ensembling weight decay m: w_i = exp(-m i), i = 0 oldest", min=0.0)
    velocity_scale: float = arg(
        0.8, help="fraction of each joint's velocity limit allowed", above=0.0, max=1.0
    )
    max_accel: float = arg(6.0, help="command acceleration limit (rad/s^2)", above=0.0)
    max_replan_jump: float = arg(
        0.05, help="largest joint step on the first step after a replan (rad)", above=0.0
    )
    limit_margin: float = arg(0.05, help="distance kept from every joint limit (rad)", min=0.0)
    image_every: int = arg(
        1, help="render the camera every n steps in sim (software rendering is slow)", min=1
    )
    realtime: bool = arg(False, help="pace the simulation at wall-clock time")
    seed: int = arg(-1, help="noise seed of the in-process policy (-1: random)")
    assets: str = arg("", help="folder of official robot descriptions")

    def run(self) -> int:
        import logging

        from innon.robots import load_robot
        from innon.sim.interface import MujocoRobot, MujocoRobotConfig

        from .broker import BrokerConfig
        from .runtime import LocalClient, Runtime, RuntimeConfig
        from .safety import SafetyConfig

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
        kin = load_robot(self.robot, assets=self.assets or None)
        if self.server:
            from openpi_client.websocket_client_policy import WebsocketClientPolicy

            client = WebsocketClientPolicy(self.server)
        else:
            from .checkpoint import load_policy

            policy = load_policy(
                self.checkpoint,
                seed=None if self.seed < 0 else self.seed,
                embodiments=(self.robot,),
                assets=self.assets or None,
            )
            client = LocalClient(policy)
        config = RuntimeConfig(
            seconds=self.seconds,
            prompt=self.prompt,
            broker=BrokerConfig(self.replan_every, self.ensemble, self.ensemble_decay),
            safety=SafetyConfig(
                velocity_scale=self.velocity_scale,
                max_replan_jump=self.max_replan_jump,
                limit_margin=self.limit_margin,
                max_accel=self.max_accel,
            ),
            image_every=self.image_every,
        )
        with MujocoRobot(kin, MujocoRobotConfig(realtime=self.realtime)) as sim:
            rt = Runtime(sim, kin, client, config)
            rec = rt.run()
            out = rt.save(self.out, original_file=str(self.checkpoint))
        c = rt.safety.counts
        lat = sorted(rec.latency_ms)
        print(
            f"innon run: {len(rec.q)} steps at {1 / rt.dt:.0f} Hz on {self.robot} ({self.env}); "
            f"{len(lat)} policy calls (median {lat[len(lat) // 2]:.1f} ms), {len(rec.policy_errors)} failed; "
            f"safety: {c.nonfinite} NaN holds, {c.velocity_clipped} velocity clips, {c.limit_clipped} limit clips; "
            f"recorded to {out}"
        )
        return 0
