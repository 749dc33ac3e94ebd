"""wandb in offline mode for the tests: an environment that keeps every file in a temporary folder
and reaches no server, and a reader for the offline run files."""

from __future__ import annotations

import json
import os
import socket
import struct
from pathlib import Path

import pytest

LOOPBACK = {"127.0.0.1", "::1", "localhost"}


@pytest.fixture
def wandb_offline(tmp_path, monkeypatch):
    """wandb offline with every file under tmp_path; a server URL nothing listens on; and a guard
    that fails any socket this process opens beyond loopback (wandb's own service is local)."""
    for k in [k for k in os.environ if k.startswith("WANDB_")]:
        monkeypatch.delenv(k)
    env = {
        "WANDB_MODE": "offline", "WANDB_DIR": tmp_path / "wandb_dir", "WANDB_CONFIG_DIR": tmp_path / "wandb_config",
        "WANDB_CACHE_DIR": tmp_path / "wandb_cache", "WANDB_DATA_DIR": tmp_path / "wandb_data",
        "WANDB_SILENT": "true", "WANDB_ERROR_REPORTING": "false", "WANDB_BASE_URL": "http://127.0.0.1:9",
    }  # fmt: skip
    for k, v in env.items():
        monkeypatch.setenv(k, str(v))
    tried = []
    real_connect, real_connect_ex = socket.socket.connect, socket.socket.connect_ex

    def check(sock, addr):
        if sock.family in (socket.AF_INET, socket.AF_INET6) and addr[0] not in LOOPBACK:
            tried.append(addr)
            raise OSError(f"test: no network ({addr})")

    monkeypatch.setattr(socket.socket, "connect", lambda s, a: (check(s, a), real_connect(s, a))[1])
    monkeypatch.setattr(socket.socket, "connect_ex", lambda s, a: (check(s, a), real_connect_ex(s, a))[1])
    yield tried
    assert not tried, f"tried to reach {tried}"


def wandb_records(path: Path):
    """The protobuf records of a ``run-<id>.wandb`` file (LevelDB log framing: 32 KiB blocks,
    7-byte record headers: crc32, length, type full/first/middle/last)."""
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert data[:4] == b":W&B", data[:7]
    block, pos, buf = 32768, 7, b""
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a header is padding
            pos += block - pos % block
            continue
        _, n, kind = struct.unpack("<IHB", data[pos : pos + 7])
        chunk, pos = data[pos + 7 : pos + 7 + n], pos + 7 + n
        if kind in (1, 4):
            r = pb.Record()
            r.ParseFromString(buf + chunk if kind == 4 else chunk)
            buf = b""
            yield r
        elif kind in (2, 3):
            buf += chunk
        else:  # zero padding up to the next block
            pos += (block - pos % block) % block


def read_run(folder: Path) -> dict:
    """Run name, project, id, job type and history {step: row} of an offline run folder."""
    (f,) = folder.glob("run-*.wandb")
    out = {"history": {}, "name": None, "project": None, "id": None, "job_type": None, "complete": False}
    for r in wandb_records(f):
        kind = r.WhichOneof("record_type")
        out["complete"] |= kind == "exit"
        if kind == "run":
            out.update(
                name=r.run.display_name, project=r.run.project, id=r.run.run_id, job_type=r.run.job_type
            )
        elif kind == "history":
            row = {it.key or "/".join(it.nested_key): json.loads(it.value_json) for it in r.history.item}
            out["history"][int(row["_step"])] = row
    return out
