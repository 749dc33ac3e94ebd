"""Policy server load: requests/s, latency percentiles, and the server's overhead over a direct call.

    .venv/bin/python benchmarks/serve.py [--requests 200] [--clients 1 4] [--threads N] [--embodiment]

A tiny Human0 with random weights (saved and loaded as a real checkpoint) is served on
127.0.0.1; openpi's own ``WebsocketClientPolicy`` sends 240x320 head images, a 59-d state and a
prompt. Measured in the same run:

- ``direct``: ``policy.infer(parse_request(obs))`` in-process — the reference (validation,
  preprocessing, model sampling, de-normalisation; what the server does per request);
- ``server``: the round trip through the websocket server, one client and several at once;
- ``overhead``: server median minus direct median (the wire, msgpack, the event loop and the
  worker-thread hand-off); and the same for a zero-cost predictor, which isolates the server's
  own cost from model-time noise. Goal: overhead < 5 ms per request at 240x320.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import threading
import time

import numpy as np

ROBOT = "innon_humanoid"


def percentiles(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f"p50 {np.percentile(a, 50):7.2f}  p90 {np.percentile(a, 90):7.2f}  p99 {np.percentile(a, 99):7.2f} ms"


def observation(rng, embodiment: bool, kin=None) -> dict:
    """One 240x320 observation: a 59-d state, or the robot's joints and its name."""
    obs = {
        "observation/images/head": rng.integers(0, 256, (240, 320, 3), dtype=np.uint8),
        "prompt": "pick up the cup",
    }
    if embodiment:
        obs["observation/joint_positions"] = kin.nominal_q.astype(np.float64)
        obs["embodiment"] = ROBOT
    else:
        obs["observation/state"] = (rng.normal(size=59) * 0.1).astype(np.float32)
        obs["embodiment"] = "human"
    return obs


def time_direct(policy, obs, n: int) -> list[float]:
    from innon.serve import parse_request

    out = []
    for _ in range(n):
        t = time.perf_counter()
        policy.infer(parse_request(obs))
        out.append((time.perf_counter() - t) * 1000)
    return out


def time_paired(policy, port: int, obs, n: int) -> tuple[list[float], list[float]]:
    """Direct call and server round trip alternated, so that machine-load drift hits both alike."""
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    from innon.serve import parse_request

    client = WebsocketClientPolicy("127.0.0.1", port)
    client.infer(obs)
    direct, server = [], []
    for _ in range(n):
        t = time.perf_counter()
        policy.infer(parse_request(obs))
        direct.append((time.perf_counter() - t) * 1000)
        t = time.perf_counter()
        client.infer(obs)
        server.append((time.perf_counter() - t) * 1000)
    return direct, server


def time_server(port: int, obs, n: int, clients: int) -> tuple[list[float], float]:
    from openpi_client.websocket_client_policy import WebsocketClientPolicy

    conns = [WebsocketClientPolicy("127.0.0.1", port) for _ in range(clients)]
    for c in conns:
        c.infer(obs)  # warm-up
    lat: list[list[float]] = [[] for _ in range(clients)]
    per = max(1, n // clients)
    barrier = threading.Barrier(clients + 1)

    def work(i: int) -> None:
        barrier.wait()
        for _ in range(per):
            t = time.perf_counter()
            conns[i].infer(obs)
            lat[i].append((time.perf_counter() - t) * 1000)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    barrier.wait()
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    return [x for xs in lat for x in xs], per * clients / wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--requests", type=int, default=200)
    ap.add_argument("--clients", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: leave torch's default)")
    ap.add_argument("--embodiment", action="store_true", help="send joint positions (FK + IK on the server)")
    args = ap.parse_args(argv)

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    from innon.serve import Policy, RobotCache, ServerConfig, load_policy, serve_in_thread
    from innon.serve.checkpoint import write_random_checkpoint

    rng = np.random.default_rng(0)
    state_obs = observation(rng, False)
    with tempfile.TemporaryDirectory() as tmp:
        policy = load_policy(write_random_checkpoint(tmp, "tiny", ("human", ROBOT)), embodiments=(ROBOT,))
    horizon = policy.action_horizon

    def zero_cost(images, prompt, state, mask, embodiment):
        return np.zeros((horizon, 59), np.float32)

    null_policy = Policy(zero_cost, action_horizon=horizon, robots=RobotCache((ROBOT,)))
    cases = [("tiny Human0, 59-d state", policy, state_obs)]
    if args.embodiment:
        from innon.robots import load_robot

        cases.append(
            ("tiny Human0, joints + embodiment (FK + IK)", policy, observation(rng, True, load_robot(ROBOT)))
        )
    # the server's own cost: the same messages with a predictor that costs nothing
    cases.append(("zero-cost predictor, 59-d state", null_policy, state_obs))

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"240x320 head image, {args.requests} requests per row, torch threads {torch.get_num_threads()}, "
        f"{os.cpu_count()} CPUs, load average {load} (shared machines: medians are noisy)"
    )
    overheads = {}
    for name, pol, obs in cases:
        time_direct(pol, obs, 5)  # warm-up
        with serve_in_thread(pol, ServerConfig(port=0)) as s:
            direct, paired = time_paired(pol, s.port, obs, args.requests)
            results = {c: time_server(s.port, obs, args.requests, c) for c in args.clients}
        print(f"\n[{name}]")
        print(f"  direct call        {percentiles(direct)}   {1000 / statistics.median(direct):8.1f} calls/s")
        print(f"  server (paired)    {percentiles(paired)}")
        for c, (lat, rps) in results.items():
            print(f"  server, {c} client{'s' if c > 1 else ' '}  {percentiles(lat)}   {rps:8.1f} req/s")
        overheads[name] = float(np.median(np.asarray(paired) - np.asarray(direct)))
        ratio = statistics.median(paired) / statistics.median(direct)
        print(
            f"  overhead over the direct call: median {overheads[name]:+.2f} ms per request "
            f"(server/direct median ratio {ratio:.2f}x)"
        )
    over = overheads[cases[-1][0]]
    verdict = "OK" if over < 5 else "MISSED"
    print(
        f"\nserver overhead at 240x320 (zero-cost predictor): {over:.2f} ms per request (goal < 5 ms): {verdict}"
    )
    print(f"with the tiny model (paired, median): {overheads[cases[0][0]]:+.2f} ms per request")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
