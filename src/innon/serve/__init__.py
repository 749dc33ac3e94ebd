"""Deployment: an openpi-compatible policy server and a retargeting runtime. See docs/SERVE.md.

Exports are lazy: command discovery (`innon --help`) imports this package and must not pull in
numpy, asyncio or websockets until a name is used.
"""

from __future__ import annotations

from innon._lazy import lazy_exports

__getattr__, __all__ = lazy_exports(
    __name__,
    {
        "broker": ("BrokerConfig", "ChunkBroker"),
        "checkpoint": ("CheckpointError", "Human0Predictor", "load_policy"),
        "policy": ("Policy", "RobotCache"),
        "protocol": ("PolicyError", "Request", "RequestError", "RequestLimits", "parse_request"),
        "runtime": ("LocalClient", "Recording", "Runtime", "RuntimeConfig"),
        "safety": ("SafetyConfig", "SafetyFilter"),
        "server": ("PolicyServer", "RunningServer", "ServerConfig", "serve_in_thread"),
        "wire": ("WireError", "WireLimits", "packb", "unpackb"),
    },
)
