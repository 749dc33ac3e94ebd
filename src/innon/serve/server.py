"""A websocket policy server speaking openpi's protocol.

Per connection (as openpi's ``WebsocketPolicyServer``): the server sends its metadata, then answers
each binary msgpack observation with one msgpack reply carrying the policy's outputs and
``server_timing`` (``infer_ms``, ``prev_total_ms`` like openpi, plus ``decode_ms`` and
``queue_ms``). Unlike openpi, a bad request gets a text reply (openpi's client raises
``RuntimeError`` with it) and the connection stays open; messages above ``max_message_bytes``
are refused by the websocket layer (close code 1009) before they are buffered. ``GET /healthz``
answers ``OK``.

Memory is bounded: at most ``max_connections`` connections (more handshakes get HTTP 503), each
buffering at most one message beyond the one being answered; at most ``max_inflight_bytes`` of
messages are decoded or waiting for the model at once (the others wait, unread); the decoded size
of a message is bounded before decoding (``wire.check_structure``). Browser handshakes (an
``Origin`` header) are refused with HTTP 403 unless the origin is in ``allowed_origins``: a web
page on the robot's PC must not reach a server on 127.0.0.1.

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
    max_connections: int = 16
    # messages being decoded or waiting for the model, over all connections (one message is always
    # let through, whatever its size)
    max_inflight_bytes: int = 64 * 2**20
    # browser origins (e.g. "http://localhost:3000") allowed to connect; clients that send no
    # Origin header (robots, openpi's client) are always allowed
    allowed_origins: tuple[str, ...] = ()
    wire: wire.WireLimits = wire.WireLimits()
    request: RequestLimits = RequestLimits()

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ValueError(f"ServerConfig.port {self.port}: must be 0..65535")
        for name in ("max_message_bytes", "max_connections", "max_inflight_bytes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"ServerConfig.{name} {value!r}: must be a positive integer")
        if isinstance(self.allowed_origins, str):
            raise ValueError("ServerConfig.allowed_origins: a tuple of origins, not one string")


@dataclass
class ServerStats:
    requests: int = 0
    replies: int = 0
    errors: int = 0
    connections: int = 0  # accepted so far
    open_connections: int = 0
    refused_connections: int = 0  # over max_connections
    refused_origins: int = 0
    inflight_bytes: int = 0
    peak_inflight_bytes: int = 0
    budget_waits: int = 0  # messages that waited for max_inflight_bytes
    last_errors: list[str] = field(default_factory=list)

    def error(self, message: str) -> None:
        self.errors += 1
        message = message[:MAX_ERROR_CHARS]
        self.last_errors = (self.last_errors + [message])[-20:]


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
        # big messages are decoded off the event loop, by few threads (each thread's malloc arena
        # keeps its peak; the in-flight budget bounds what they hold anyway)
        self._decoder = concurrent.futures.ThreadPoolExecutor(
            max_workers=2, thread_name_prefix="innon-decode"
        )
        self._admitted: set[ServerConnection] = set()
        self._watchers: set[asyncio.Task] = set()
        self._budget_waiters: list[asyncio.Future] = []
        self.metadata = {
            **policy.metadata,
            "protocol": "openpi-msgpack-numpy",
            "max_message_bytes": config.max_message_bytes,
        }
        self._metadata_bytes = wire.packb(self.metadata)

    def _process_request(self, connection: ServerConnection, request):
        """Handshake gate: /healthz, the Origin allow-list, the connection cap."""
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        origins = request.headers.get_all("Origin")
        if any(o not in self.config.allowed_origins for o in origins):
            self.stats.refused_origins += 1
            log.warning("refused a browser handshake from origin %s", origins[0][:200])
            return connection.respond(
                http.HTTPStatus.FORBIDDEN,
                "innon serve: cross-origin websocket connections are refused (allow an origin with "
                "--allow-origins)\n",
            )
        # counted from here (not from the handler), so that concurrent handshakes cannot overshoot
        if len(self._admitted) >= self.config.max_connections:
            self.stats.refused_connections += 1
            return connection.respond(
                http.HTTPStatus.SERVICE_UNAVAILABLE,
                f"innon serve: busy, at most {self.config.max_connections} connections\n",
            )
        self._admitted.add(connection)
        task = asyncio.get_running_loop().create_task(self._release_when_closed(connection))
        self._watchers.add(task)
        task.add_done_callback(self._watchers.discard)
        return None

    async def _release_when_closed(self, connection: ServerConnection) -> None:
        try:
            await connection.wait_closed()
        finally:
            self._admitted.discard(connection)

    async def _acquire(self, n: int) -> None:
        """Wait until ``n`` more message bytes fit into ``max_inflight_bytes`` (or nothing is in flight).

        Event-loop only (no lock needed); waiters are woken by :meth:`_release` and re-check.
        """
        cap = self.config.max_inflight_bytes
        if self.stats.inflight_bytes and self.stats.inflight_bytes + n > cap:
            self.stats.budget_waits += 1
        while self.stats.inflight_bytes and self.stats.inflight_bytes + n > cap:
            waiter = asyncio.get_running_loop().create_future()
            self._budget_waiters.append(waiter)
            try:
                await waiter
            finally:
                if waiter in self._budget_waiters:
                    self._budget_waiters.remove(waiter)
        self.stats.inflight_bytes += n
        self.stats.peak_inflight_bytes = max(self.stats.peak_inflight_bytes, self.stats.inflight_bytes)

    def _release(self, n: int) -> None:
        # synchronous: a cancelled handler (its client gone) still returns its bytes
        self.stats.inflight_bytes -= n
        waiters, self._budget_waiters = self._budget_waiters, []
        for w in waiters:
            if not w.done():
                w.set_result(None)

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
                request = await loop.run_in_executor(self._decoder, self._decode, message)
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
        self.stats.open_connections += 1
        log.info("connection from %s", ws.remote_address)
        prev_total_ms = None
        try:
            await ws.send(self._metadata_bytes)
            while True:
                message = await ws.recv()
                t0 = time.monotonic()
                n = len(message)
                await self._acquire(n)
                try:
                    out = await self._answer(message, prev_total_ms)
                finally:
                    del message  # not held while the reply is sent
                    self._release(n)
                await ws.send(out)
                prev_total_ms = (time.monotonic() - t0) * 1000
        except websockets.ConnectionClosed:
            pass
        finally:
            self.stats.open_connections -= 1

    async def serve(self, on_ready=None, stop: asyncio.Event | None = None) -> None:
        """Serve until ``stop`` is set (forever without one); ``on_ready(port)`` once listening."""
        async with serve(
            self.handler,
            self.config.host,
            self.config.port,
            compression=None,
            max_size=self.config.max_message_bytes,
            # stop reading a connection's socket while one of its messages waits unread: a client
            # cannot queue up more than one message beyond the one being answered
            max_queue=(0, 0),
            process_request=self._process_request,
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
        self._decoder.shutdown(wait=False, cancel_futures=True)


def limit_heap_retention(mmap_threshold: int = 4 * 2**20) -> bool:
    """Have glibc serve allocations above ``mmap_threshold`` with mmap, returned to the OS on free.

    glibc raises its mmap threshold after a big block is freed (up to 32 MiB), so the buffers of
    large messages afterwards come from the heap, which keeps its peak: the server's RSS would stay
    at its worst moment. Process-wide, Linux/glibc only (returns False elsewhere); `innon serve`
    calls it at startup.
    """
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return False
    m_mmap_threshold = -3  # mallopt parameter, malloc.h
    return bool(libc.mallopt(m_mmap_threshold, int(mmap_threshold)))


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
