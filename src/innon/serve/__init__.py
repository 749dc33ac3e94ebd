"""Deployment: an openpi-compatible policy server and a retargeting runtime. See docs/SERVE.md."""

from .policy import Policy, RobotCache
from .protocol import PolicyError, Request, RequestError, RequestLimits, parse_request
from .server import PolicyServer, RunningServer, ServerConfig, serve_in_thread
from .wire import WireError, WireLimits, packb, unpackb

__all__ = [
    "Policy",
    "PolicyError",
    "PolicyServer",
    "Request",
    "RequestError",
    "RequestLimits",
    "RobotCache",
    "RunningServer",
    "ServerConfig",
    "WireError",
    "WireLimits",
    "packb",
    "parse_request",
    "serve_in_thread",
    "unpackb",
]
