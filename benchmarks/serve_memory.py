"""Server memory under many connections with big messages: RSS of a real `innon serve` process.

    .venv/bin/python benchmarks/serve_memory.py [--clients 40] [--mb 25] [--junk]

Starts `innon serve` on a tiny random checkpoint in a subprocess, opens ``--clients`` websocket
connections at once, each sending one legal observation of about ``--mb`` MB (two 2048x2048
cameras plus padding in a third), and samples the server's RSS from /proc: before, peak, and
after every client has gone. ``--junk`` adds 4 MB of nested msgpack lists to each message (the
kind that inflates on decode; refused before decoding since the object bound). Prints one line
per figure and how the clients fared (replied, refused with HTTP 503, errors).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import websockets
import websockets.sync.client


def rss_mb(pid: int) -> float:
    text = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"VmRSS:\s+(\d+) kB", text).group(1)) / 1024


def message(mb: float, junk: bool) -> bytes:
    from innon.serve import wire

    side = 2048
    rng = np.random.default_rng(0)
    cam = rng.integers(0, 256, (side, side, 3), dtype=np.uint8)
    rest = max(0, int(mb * 1e6) - 2 * cam.nbytes)
    obs = {
        "observation/images/head": cam,
        "observation/images/wrist": cam,
        "observation/images/pad": np.zeros((max(1, rest // (side * 3)), side, 3), np.uint8),
        "observation/state": np.zeros(59, np.float32),
        "prompt": "x",
        "embodiment": "human",
    }
    if junk:  # 1 byte per list on the wire, ~56 once decoded
        obs["junk"] = [[[] for _ in range(4000)] for _ in range(1000)]
    return msgpack.packb(obs, default=wire._pack_default, use_bin_type=True)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clients", type=int, default=40)
    ap.add_argument("--mb", type=float, default=25.0)
    ap.add_argument("--junk", action="store_true")
    args = ap.parse_args()

    from innon.serve.checkpoint import write_random_checkpoint

    tmp = tempfile.mkdtemp()
    ckpt = write_random_checkpoint(Path(tmp) / "ckpt", "tiny", ("human",))
    cmd = [sys.executable, "-m", "innon.cli", "serve", str(ckpt), "--port", "0", "--seed", "0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=os.environ)
    port = None
    for line in proc.stdout:
        m = re.search(r"on ws://127\.0\.0\.1:(\d+)", line)
        if m:
            port = int(m.group(1))
            break
    assert port, "server did not start"
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()  # drain logs
    payload = message(args.mb, args.junk)
    time.sleep(1.0)
    before = rss_mb(proc.pid)
    peak = [before]
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], rss_mb(proc.pid))
            time.sleep(0.01)

    outcome: dict[str, int] = {"replied": 0, "error reply": 0, "refused 503": 0, "failed": 0}
    lock = threading.Lock()
    start = threading.Barrier(args.clients)

    def client() -> None:
        kind = "failed"
        try:
            start.wait(60)
            with websockets.sync.client.connect(
                f"ws://127.0.0.1:{port}", max_size=None, open_timeout=60
            ) as ws:
                ws.recv(timeout=60)
                ws.send(payload)
                reply = ws.recv(timeout=300)
                kind = "error reply" if isinstance(reply, str) else "replied"
        except websockets.InvalidStatus as e:
            kind = "refused 503" if e.response.status_code == 503 else "failed"
        except Exception:  # counted below
            kind = "failed"
        with lock:
            outcome[kind] += 1

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.perf_counter()
    threads = [threading.Thread(target=client) for _ in range(args.clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    time.sleep(3.0)
    done.set()
    after = rss_mb(proc.pid)
    proc.terminate()
    proc.wait(timeout=30)
    print(
        f"{args.clients} clients x {len(payload) / 1e6:.1f} MB messages{' (+ nested junk)' if args.junk else ''}:"
    )
    print(
        f"  server RSS before {before:.0f} MB, peak {peak[0]:.0f} MB, 3 s after the last client {after:.0f} MB"
    )
    print(f"  clients: {outcome}; {wall:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
