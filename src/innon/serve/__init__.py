"""Deployment: an openpi-compatible policy server and a retargeting runtime. See docs/SERVE.md."""

from .broker import BrokerConfig, ChunkBroker
from .checkpoint import CheckpointError, Human0Predictor, load_policy
from .policy import Policy, RobotCache
from .protocol import PolicyError, Request, RequestError, RequestLimits, parse_request
from .runtime import LocalClient, Recording, Runtime, RuntimeConfig
from .safety import SafetyConfig, SafetyFilter
from .server import PolicyServer, RunningServer, ServerConfig, serve_in_thread
from .wire import WireError, WireLimits, packb, unpackb

__all__ = [
    "BrokerConfig",
    "CheckpointError",
    "ChunkBroker",
    "Human0Predictor",
    "LocalClient",
    "Recording",
    "Runtime",
    "RuntimeConfig",
    "SafetyConfig",
    "SafetyFilter",
    "load_policy",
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
