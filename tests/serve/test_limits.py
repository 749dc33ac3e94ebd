"""The server's memory caps and its Origin check, against real servers on 127.0.0.1."""

from __future__ import annotations

import threading
import time
import tracemalloc
import urllib.request

import msgpack
import numpy as np
import pytest
import websockets
import websockets.sync.client

from innon.serve import Policy, ServerConfig, WireError, serve_in_thread, wire
from innon.serve.server import ERROR_PREFIX
from innon.space.layout import DIM

H = 4


def _policy(gate: threading.Event | None = None) -> Policy:
    """A real Policy around a cheap predictor (optionally held until ``gate`` opens)."""

    def predict(images, prompt, state, mask, embodiment):
        if gate is not None:
            assert gate.wait(30)
        return np.tile(state, (H, 1))

    return Policy(predict, action_horizon=H)


def _obs(image_side: int = 64) -> dict:
    rng = np.random.default_rng(0)
    return {
        "observation/images/head": rng.integers(0, 256, (image_side, image_side, 3), dtype=np.uint8),
        "observation/state": np.linspace(-1, 1, DIM).astype(np.float32),
        "prompt": "x",
        "embodiment": "human",
    }


def _connect(server, **kw):
    ws = websockets.sync.client.connect(server.url, max_size=None, open_timeout=10, **kw)
    wire.unpackb(ws.recv(timeout=10))  # metadata
    return ws


def _wait_for(cond, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("condition not reached")
        time.sleep(0.02)


def test_server_config_rejects_non_positive_limits():
    for field in ("max_message_bytes", "max_connections", "max_inflight_bytes"):
        for bad in (0, -1):
            with pytest.raises(ValueError, match=field):
                ServerConfig(**{field: bad})
    with pytest.raises(ValueError, match="allowed_origins"):
        ServerConfig(allowed_origins="http://localhost")


def test_connections_beyond_the_cap_get_503_until_one_closes():
    with serve_in_thread(_policy(), ServerConfig(port=0, max_connections=2)) as server:
        a, b = _connect(server), _connect(server)
        with pytest.raises(websockets.InvalidStatus) as e:
            _connect(server)
        assert e.value.response.status_code == 503
        assert server.server.stats.refused_connections == 1
        with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/healthz", timeout=5) as r:
            assert r.status == 200  # health checks are not connections
        b.send(wire.packb(_obs()))
        assert "actions" in wire.unpackb(b.recv(timeout=10))  # admitted ones are served
        a.close()

        def reconnects() -> bool:
            try:
                _connect(server).close()
                return True
            except websockets.InvalidStatus:
                return False

        _wait_for(reconnects)  # the slot is released once the connection is gone
        b.close()


def test_browser_handshakes_from_other_origins_are_refused():
    with serve_in_thread(_policy(), ServerConfig(port=0)) as server:
        # a web page on the robot's PC: its browser sends its Origin
        for origin in ("http://evil.example", "http://127.0.0.1:8000", "null"):
            with pytest.raises(websockets.InvalidStatus) as e:
                _connect(server, origin=origin)
            assert e.value.response.status_code == 403
        assert server.server.stats.refused_origins == 3
        with _connect(server) as ws:  # robots and openpi's client send no Origin
            ws.send(wire.packb(_obs()))
            assert "actions" in wire.unpackb(ws.recv(timeout=10))
    allowed = ServerConfig(port=0, allowed_origins=("http://localhost:3000",))
    with serve_in_thread(_policy(), allowed) as server:
        _connect(server, origin="http://localhost:3000").close()
        with pytest.raises(websockets.InvalidStatus):
            _connect(server, origin="http://localhost:3001")


def _nested(n_lists: int = 250, per_list: int = 4000) -> list:
    # 1 byte per empty list on the wire, 56 bytes each once decoded
    return [[[] for _ in range(per_list)] for _ in range(n_lists)]


def test_nested_msgpack_is_refused_before_it_is_inflated():
    message = msgpack.packb(_nested())
    assert len(message) < 1.1e6  # a legal size: 1 MB holding a million objects
    tracemalloc.start()
    try:
        t = time.perf_counter()
        with pytest.raises(WireError, match="more than 65536 msgpack objects"):
            wire.unpackb(message)
        elapsed = time.perf_counter() - t
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2e6, peak  # decoding it took ~60 MB
    assert elapsed < 2.0
    deep = b"\x91" * 40 + b"\x00"  # [[[...[0]...]]]
    with pytest.raises(WireError, match="nested deeper than 16"):
        wire.unpackb(deep)
    # a normal observation is far below the object limit
    assert wire.check_structure(wire.packb(_obs())) < 100


def test_a_nested_message_through_the_server_is_a_bad_request():
    with serve_in_thread(_policy(), ServerConfig(port=0)) as server, _connect(server) as ws:
        ws.send(msgpack.packb({**_obs(), "junk": _nested()}, default=wire._pack_default))
        reply = ws.recv(timeout=30)
        assert isinstance(reply, str) and reply.startswith(ERROR_PREFIX + "bad request")
        assert "msgpack objects" in reply
        ws.send(wire.packb(_obs()))
        assert "actions" in wire.unpackb(ws.recv(timeout=10))


def test_in_flight_bytes_are_capped_and_waiting_messages_are_answered_later():
    gate = threading.Event()
    message = wire.packb(_obs(image_side=700))  # 1.5 MB
    n = len(message)
    config = ServerConfig(port=0, max_inflight_bytes=int(1.5 * n))
    with serve_in_thread(_policy(gate), config) as server:
        stats = server.server.stats
        conns = [_connect(server) for _ in range(3)]
        try:
            for ws in conns:
                ws.send(message)
            # the first is held by the predictor; the two others wait, undecoded
            _wait_for(lambda: stats.budget_waits == 2)
            assert stats.inflight_bytes == n and stats.requests == 1
            gate.set()
            for ws in conns:
                reply = wire.unpackb(ws.recv(timeout=30))
                np.testing.assert_array_equal(reply["actions"][0], _obs()["observation/state"])
        finally:
            gate.set()
            for ws in conns:
                ws.close()
        assert stats.peak_inflight_bytes <= 1.5 * n and stats.replies == 3
        _wait_for(lambda: stats.inflight_bytes == 0)
