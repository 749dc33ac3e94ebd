"""A websocket policy server speaking openpi's protocol.

Per connection (as openpi's ``WebsocketPolicyServer``): the server sends its metadata, then answers
each binary msgpack observation with one msgpack reply carrying the policy's outputs and
``server_timing`` (``infer_ms``, ``prev_total_ms`` like openpi, plus ``decode_ms`` and
``queue_ms``). Unlike openpi, a bad request gets a text reply (openpi's client raises
``RuntimeError`` with it) and the connection stays open; messages above ``max_message_bytes``
are refused by the websocket layer (close code 1009) before they are buffered. ``GET /healthz``
answers ``OK``.

Model calls run in one worker thread behind a lock, so clients are served in turn while the
event loop keeps every connection (handshakes, pings, other clients' messages) alive.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import http
import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

import websockets
from websockets.asyncio.server import ServerConnection, serve

from . import wire
from .protocol import PolicyError, Request, RequestError, RequestLimits, parse_request

log = logging.getLogger("innon.serve")

ERROR_PREFIX = "innon.serve error: "
DECODE_IN_THREAD_BYTES = 1 << 20
MAX_ERROR_CHARS = 2000


class ServablePolicy(Protocol):
    metadata: dict

    def infer(self, request: Request) -> dict: ...


@dataclass(frozen=True)
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 8000
    max_message_bytes: int = 32 * 2**20
    wire: wire.WireLimits = wire.WireLimits()
    request: RequestLimits = RequestLimits()


@dataclass
class ServerStats:
    requests: int = 0
    replies: int = 0
    errors: int = 0
    connections: int = 0
    last_errors: list[str] = field(default_factory=list)

    def error(self, message: str) -> None:
        self.errors += 1
        message = message[:MAX_ERROR_CHARS]
        self.last_errors = (self.last_errors + [message])[-20:]


def _health_check(connection: ServerConnection, request):
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


class PolicyServer:
    """Serve ``policy`` (anything with ``metadata`` and ``infer(Request) -> dict``)."""

    def __init__(self, policy: ServablePolicy, config: ServerConfig = ServerConfig()):
        self.policy = policy
        self.config = config
        self.stats = ServerStats()
        self._lock = threading.Lock()
        self._executor = concurrent.futures.ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="innon-infer"
        )
        self.metadata = {
            **policy.metadata,
            "protocol": "openpi-msgpack-numpy",
            "max_message_bytes": config.max_message_bytes,
        }
        self._metadata_bytes = wire.packb(self.metadata)

    def _decode(self, message: bytes) -> Request:
        return parse_request(wire.unpackb(message, self.config.wire), self.config.request)

    def _infer_locked(self, request: Request, t_submit: float) -> tuple[dict, float, float]:
        with self._lock:
            t0 = time.monotonic()
            reply = self.policy.infer(request)
            return reply, t0 - t_submit, time.monotonic() - t0

    async def _answer(self, message, prev_total_ms: float | None = None) -> bytes | str:
        t0 = time.monotonic()
        self.stats.requests += 1
        try:
            if isinstance(message, str):
                raise RequestError("<message>", "expected a binary msgpack message, got a text frame")
            loop = asyncio.get_running_loop()
            if len(message) > DECODE_IN_THREAD_BYTES:
                # a big message of many small objects takes long to decode: keep the loop free
                request = await loop.run_in_executor(None, self._decode, message)
            else:
                request = self._decode(message)
            t1 = time.monotonic()
            reply, queue_s, infer_s = await loop.run_in_executor(
                self._executor, self._infer_locked, request, t1
            )
        except (wire.WireError, RequestError, PolicyError) as e:
            # client-chosen key names end up in the message: keep it short
            text = f"{ERROR_PREFIX}bad request: {e}"[:MAX_ERROR_CHARS]
            self.stats.error(text)
            return text
        except Exception as e:  # a policy bug must not take the server down for everyone
            log.exception("policy failed")
            text = f"{ERROR_PREFIX}internal error: {type(e).__name__}: {e}"
            self.stats.error(text)
            return text
        reply["server_timing"] = {
            "decode_ms": (t1 - t0) * 1000,
            "queue_ms": queue_s * 1000,
            "infer_ms": infer_s * 1000,
        }
        if prev_total_ms is not None:
            reply["server_timing"]["prev_total_ms"] = prev_total_ms
        try:
            data = wire.packb(reply)
        except TypeError as e:
            text = f"{ERROR_PREFIX}internal error: reply not encodable: {e}"
            self.stats.error(text)
            return text
        self.stats.replies += 1
        return data

    async def handler(self, ws: ServerConnection) -> None:
        self.stats.connections += 1
        log.info("connection from %s", ws.remote_address)
        await ws.send(self._metadata_bytes)
        prev_total_ms = None
        try:
            while True:
                message = await ws.recv()
                t0 = time.monotonic()
                out = await self._answer(message, prev_total_ms)
                await ws.send(out)
                prev_total_ms = (time.monotonic() - t0) * 1000
        except websockets.ConnectionClosed:
            pass

    async def serve(self, on_ready=None, stop: asyncio.Event | None = None) -> None:
        """Serve until ``stop`` is set (forever without one); ``on_ready(port)`` once listening."""
        async with serve(
            self.handler,
            self.config.host,
            self.config.port,
            compression=None,
            max_size=self.config.max_message_bytes,
            process_request=_health_check,
        ) as server:
            port = server.sockets[0].getsockname()[1]
            log.info("serving on ws://%s:%d", self.config.host, port)
            if on_ready is not None:
                on_ready(port)
            if stop is None:
                await server.serve_forever()
            else:
                await stop.wait()

    def serve_forever(self) -> None:
        asyncio.run(self.serve())

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)


@dataclass
class RunningServer:
    host: str
    port: int
    server: PolicyServer

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"


@contextlib.contextmanager
def serve_in_thread(policy: ServablePolicy, config: ServerConfig | None = None) -> Iterator[RunningServer]:
    """Run a server on a background thread (port 0 picks a free port); stops on exit."""
    config = config or ServerConfig(port=0)
    server = PolicyServer(policy, config)
    loop = asyncio.new_event_loop()
    stop = asyncio.Event()
    ready = threading.Event()
    port: list[int] = []
    errors: list[BaseException] = []

    def on_ready(p: int) -> None:
        port.append(p)
        ready.set()

    def main() -> None:
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(server.serve(on_ready, stop))
        except BaseException as e:  # surfaced to the caller below
            errors.append(e)
        finally:
            ready.set()
            loop.close()

    thread = threading.Thread(target=main, name="innon-serve", daemon=True)
    thread.start()
    ready.wait()
    if not port:
        thread.join(timeout=5)
        raise RuntimeError(f"policy server failed to start: {errors[0] if errors else 'unknown'}")
    try:
        yield RunningServer(config.host, port[0], server)
    finally:
        loop.call_soon_threadsafe(stop.set)
        thread.join(timeout=10)
        server.close()
