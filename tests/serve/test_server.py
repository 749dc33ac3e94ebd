"""A real policy server on 127.0.0.1, spoken to by openpi's own client and by hostile ones."""

from __future__ import annotations

import pickle
import threading
import urllib.request

import msgpack
import numpy as np
import pytest
import websockets.sync.client
from openpi_client import msgpack_numpy as openpi_msgpack
from openpi_client.websocket_client_policy import WebsocketClientPolicy

from innon.serve import ServerConfig, parse_request, serve_in_thread, wire
from innon.serve.server import ERROR_PREFIX
from innon.space import layout
from innon.space.layout import DIM


def observation(seed: int = 0, prompt: str = "pick up the cup") -> dict:
    rng = np.random.default_rng(seed)
    return {
        "observation/images/head": rng.integers(0, 256, (240, 320, 3), dtype=np.uint8),
        "observation/state": rng.normal(size=DIM).astype(np.float32) * 0.1,
        "prompt": prompt,
        "embodiment": "human",
    }


def expected(policy, obs) -> np.ndarray:
    return policy.infer(parse_request(obs))["actions"]


@pytest.fixture(scope="module")
def server(serve_policy):
    with serve_in_thread(serve_policy, ServerConfig(port=0, max_message_bytes=8 * 2**20)) as s:
        yield s


def test_openpi_client_gets_a_well_formed_chunk(server, serve_policy):
    client = WebsocketClientPolicy("127.0.0.1", server.port)
    meta = client.get_server_metadata()
    assert meta["action_dim"] == DIM and meta["action_horizon"] == serve_policy.action_horizon
    assert meta["protocol"] == "openpi-msgpack-numpy"
    obs = observation()
    reply = client.infer(obs)
    a = reply["actions"]
    assert a.shape == (serve_policy.action_horizon, DIM) and a.dtype == np.float32
    assert np.all(np.isfinite(a))
    np.testing.assert_allclose(a, expected(serve_policy, obs), rtol=1e-5, atol=1e-5)
    assert reply["action_mask"].shape == (DIM,) and reply["action_mask"].dtype == np.bool_
    assert {"infer_ms", "decode_ms", "queue_ms"} <= set(reply["server_timing"])
    reply2 = client.infer(obs)
    assert "prev_total_ms" in reply2["server_timing"]  # openpi's field, from the second request on
    # nested maps are the same observation
    nested = {
        "observation": {"images": {"head": obs["observation/images/head"]}, "state": obs["observation/state"]}
    }
    nested["prompt"], nested["embodiment"] = obs["prompt"], "human"
    np.testing.assert_allclose(client.infer(nested)["actions"], a, atol=1e-5)


def test_healthz(server):
    with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/healthz", timeout=5) as r:
        assert r.status == 200 and r.read() == b"OK\n"


class _Boom:
    marker = None

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def bad_messages(tmp_path) -> list[tuple[str, object]]:
    """100 bad requests of many kinds, as raw websocket payloads."""
    good = observation(1)
    img = good["observation/images/head"]
    pack = openpi_msgpack.packb
    _Boom.marker = tmp_path / "unpickled"
    pickled = pickle.dumps(np.array([_Boom()], dtype=object))
    rng = np.random.default_rng(0)
    out: list[tuple[str, object]] = []
    for _ in range(12):
        out.append(("garbage", rng.integers(0, 256, int(rng.integers(1, 5000)), dtype=np.uint8).tobytes()))
    out += [
        ("text frame", "hello"),
        ("empty", b""),
        ("truncated", pack(good)[:-7]),
        ("trailing", pack(good) + b"\0"),
    ]
    for v in (1, "x", [1, 2], None, 3.5, True):
        out.append(("not a map", pack(v)))
    for key in ("observation/images/head", "observation/state", "prompt", "embodiment"):
        out.append((f"missing {key}", pack({k: v for k, v in good.items() if k != key})))
    wrong_types = {
        "observation/images/head": ["img", 3, img.astype(np.float32), img.astype(np.int16), {"a": 1}],
        "observation/state": ["s", 1.0, np.zeros(DIM, np.bool_), [[1.0]], {"x": 1}],
        "prompt": [5, np.zeros(3), ["a"], {"p": 1}],
        "embodiment": [3, ["g1"], np.zeros(2)],
    }
    for key, values in wrong_types.items():
        for v in values:
            out.append((f"wrong type {key}", pack({**good, key: v})))
    wrong_shapes = {
        "observation/images/head": [
            img[..., :2],
            img[0],
            img[None],
            np.zeros((4, 5, 6), np.uint8),
            np.zeros((0, 5, 3), np.uint8),
            np.zeros((3000, 2, 3), np.uint8),
        ],
        "observation/state": [
            np.zeros(58, np.float32),
            np.zeros(60, np.float32),
            np.zeros((2, DIM), np.float32),
            np.zeros((), np.float32),
            np.full(DIM, np.nan, np.float32),
            np.full(DIM, np.inf, np.float32),
        ],
        "observation/state_mask": [np.ones(58, bool), np.ones(DIM, np.float32), "yes"],
    }
    for key, values in wrong_shapes.items():
        for v in values:
            out.append((f"wrong shape {key}", pack({**good, key: v})))
    out.append(("unknown embodiment", pack({**good, "embodiment": "../../etc/passwd"})))
    out.append(("unknown embodiment", pack({**good, "embodiment": "not_a_robot"})))
    no_embodiment = {k: v for k, v in good.items() if k != "embodiment"}
    out.append(
        ("joints without embodiment", pack({**no_embodiment, "observation/joint_positions": np.zeros(7)}))
    )
    out.append(
        ("human joints", pack({**good, "embodiment": "human", "observation/joint_positions": np.zeros(7)}))
    )
    out.append(("huge prompt", pack({**good, "prompt": "x" * 100_000})))
    out.append(("too many keys", pack({**good, **{f"k{i}": i for i in range(100)}})))
    out.append(
        ("too many cameras", pack({**good, **{f"observation/images/c{i}": img[:8, :8] for i in range(10)}}))
    )
    out.append(("deep nesting", pack({**good, "a": {"b": {"c": {"d": {"e": {"f": 1}}}}}})))
    out.append(("bad camera name", pack({**good, "observation/images/": img})))
    arr = {b"__ndarray__": True, b"data": b"\0" * 8, b"dtype": "<f4", b"shape": [2]}
    raw = lambda m: msgpack.packb(m, use_bin_type=True, default=openpi_msgpack.pack_array)  # noqa: E731
    out.append(
        (
            "pickled object array",
            raw({**good, "observation/state": {**arr, b"dtype": "|O", b"data": pickled, b"shape": [1]}}),
        )
    )
    out.append(
        (
            "msgpack-numpy pickle",
            raw(
                {
                    "observation/state": {
                        b"nd": True,
                        b"type": "|O",
                        b"kind": b"O",
                        b"shape": [1],
                        b"data": pickled,
                    }
                }
            ),
        )
    )
    out.append(("ext type", raw({"observation/state": msgpack.ExtType(42, pickled)})))
    out.append(
        (
            "lying shape",
            raw(
                {
                    **{k: v for k, v in good.items() if k != "observation/state"},
                    "observation/state": {**arr, b"shape": [10**12]},
                }
            ),
        )
    )
    out.append(("byte count mismatch", raw({"observation/state": {**arr, b"shape": [3]}})))
    out.append(("structured dtype", raw({"observation/state": {**arr, b"dtype": "|V8", b"shape": [1]}})))
    out.append(
        ("npgeneric bytes", raw({"prompt": {b"__npgeneric__": True, b"data": pickled, b"dtype": "|O"}}))
    )
    out.append(
        (
            "huge claimed array",
            raw({"observation/images/head": {**arr, b"dtype": "|u1", b"shape": [50000, 50000, 3]}}),
        )
    )
    while len(out) < 100:  # random byte flips of a good message
        data = bytearray(pack(good))
        for j in rng.integers(0, 64, 4):
            data[int(j)] ^= 0xFF
        out.append(("bit flips", bytes(data)))
    return out[:100]


def test_100_bad_requests_leave_the_server_serving_correct_answers(server, serve_policy, tmp_path):
    bad = bad_messages(tmp_path)
    assert len(bad) == 100
    client = WebsocketClientPolicy("127.0.0.1", server.port)
    good = observation(2)
    want = expected(serve_policy, good)
    errors_before = server.server.stats.errors
    with websockets.sync.client.connect(f"ws://127.0.0.1:{server.port}", max_size=None) as ws:
        openpi_msgpack.unpackb(ws.recv())  # metadata
        for i, (kind, payload) in enumerate(bad):
            ws.send(payload)
            reply = ws.recv(timeout=30)
            # bit flips may land in image bytes and yield a valid request; everything else must be refused
            if kind != "bit flips":
                assert isinstance(reply, str) and reply.startswith(ERROR_PREFIX), (kind, reply)
            if i % 10 == 0:  # meanwhile, another client keeps getting correct answers
                np.testing.assert_allclose(client.infer(good)["actions"], want, rtol=1e-5, atol=1e-5)
    assert server.server.stats.errors - errors_before >= 90
    assert not (tmp_path / "unpickled").exists()
    np.testing.assert_allclose(client.infer(good)["actions"], want, rtol=1e-5, atol=1e-5)


def test_error_replies_raise_in_openpi_client_and_the_connection_stays_usable(server, serve_policy):
    client = WebsocketClientPolicy("127.0.0.1", server.port)
    with pytest.raises(RuntimeError, match="observation/state"):
        client.infer({**observation(), "observation/state": np.zeros(3, np.float32)})
    good = observation(3)
    np.testing.assert_allclose(
        client.infer(good)["actions"], expected(serve_policy, good), rtol=1e-5, atol=1e-5
    )


def test_oversized_message_closes_only_that_connection(server, serve_policy):
    client = WebsocketClientPolicy("127.0.0.1", server.port)
    with websockets.sync.client.connect(f"ws://127.0.0.1:{server.port}", max_size=None) as ws:
        ws.recv()
        ws.send(wire.packb({"observation/images/head": np.zeros(9 * 2**20, np.uint8)}))
        with pytest.raises(websockets.ConnectionClosed) as e:
            ws.recv(timeout=30)
        assert e.value.rcvd is not None and e.value.rcvd.code == 1009  # message too big
    good = observation(4)
    np.testing.assert_allclose(
        client.infer(good)["actions"], expected(serve_policy, good), rtol=1e-5, atol=1e-5
    )
    WebsocketClientPolicy("127.0.0.1", server.port).infer(good)  # new connections still welcome


def test_concurrent_clients_are_all_served_correctly(server, serve_policy):
    n_clients, n_requests = 6, 4
    obs = [observation(10 + i, prompt=f"task {i}") for i in range(n_clients)]
    want = [expected(serve_policy, o) for o in obs]
    results: dict[int, list] = {}
    failures: list[BaseException] = []
    start = threading.Barrier(n_clients)

    def worker(i: int) -> None:
        try:
            c = WebsocketClientPolicy("127.0.0.1", server.port)
            start.wait(timeout=30)
            results[i] = [c.infer(obs[i])["actions"] for _ in range(n_requests)]
        except BaseException as e:  # reported below
            failures.append(e)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(n_clients)]
    # an idle connection (open, never sending) must not block anyone
    with websockets.sync.client.connect(f"ws://127.0.0.1:{server.port}", max_size=None) as idle:
        idle.recv()
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
    assert not failures, failures
    for i in range(n_clients):
        assert len(results[i]) == n_requests
        for a in results[i]:
            np.testing.assert_allclose(a, want[i], rtol=1e-5, atol=1e-5)


def test_joint_positions_are_converted_and_joint_targets_come_back(server, serve_policy):
    from innon.robots import load_robot

    from .conftest import ROBOT

    robot = load_robot(ROBOT)
    client = WebsocketClientPolicy("127.0.0.1", server.port)
    assert ROBOT in client.get_server_metadata()["embodiments"]
    q = robot.random_q(1, np.random.default_rng(0), margin=0.1)[0]
    obs = {
        "observation/images/head": observation()["observation/images/head"],
        "observation/joint_positions": q,
        "embodiment": ROBOT,
        "prompt": "wave",
    }
    reply = client.infer(obs)
    hc, mask = robot.forward(q[None], episode_world=True)
    # forward kinematics on the server, in the episode world the training data uses
    np.testing.assert_allclose(reply["state"], hc[0], atol=1e-5)
    assert np.abs(reply["state"][layout.HEAD_POSITION]).max() < 1e-6
    np.testing.assert_array_equal(reply["state_mask"], mask[0])
    H = serve_policy.action_horizon
    joints = reply["joint_actions"]
    assert joints.shape == (H, robot.nq) and np.all(np.isfinite(joints))
    assert np.all(joints >= robot.lower - 1e-6) and np.all(joints <= robot.upper + 1e-6)
    assert reply["joint_names"] == list(robot.joint_names)
    # the joint chunk is the robot's own retargeting of the returned human-centric chunk
    want = robot.inverse(reply["actions"].astype(np.float64), np.broadcast_to(mask[0], (H, 59)), q_init=q)
    np.testing.assert_allclose(joints, want, atol=1e-4)
    with pytest.raises(RuntimeError, match="joints"):
        client.infer({**obs, "observation/joint_positions": q[:-1]})


def test_innon_serve_command_serves_openpi_clients(checkpoint_dir):
    import os
    import re
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "innon.cli", "serve", str(checkpoint_dir), "--port", "0", "--seed", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ)
    try:
        port = None
        for line in proc.stdout:  # the command prints its address once it listens
            m = re.search(r"on ws://127\.0\.0\.1:(\d+)", line)
            if m:
                port = int(m.group(1))
                break
        assert port, "innon serve did not report its address"
        client = WebsocketClientPolicy("127.0.0.1", port)
        assert client.get_server_metadata()["policy"] == "human0:tiny"
        reply = client.infer(observation())
        assert reply["actions"].shape == (client.get_server_metadata()["action_horizon"], DIM)
    finally:
        proc.terminate()
        proc.wait(timeout=30)


@pytest.mark.parametrize("shape", [(1, 2048, 3), (2048, 1, 3), (1, 1, 3), (3, 480, 640), (720, 1280, 3)])
def test_any_image_size_and_layout_is_served(serve_policy, shape):
    obs = {**observation(), "observation/images/head": np.full(shape, 128, np.uint8)}
    a = serve_policy.infer(parse_request(obs))["actions"]
    assert a.shape == (serve_policy.action_horizon, DIM) and np.all(np.isfinite(a))
