"""`innon convert` never destroys data, never hangs, stops on environment errors, cleans up after kills.

Real conversions, real worker processes killed with SIGKILL, a real file-size limit of the kernel
(EFBIG), real lock owners (processes that hold the lock and are killed); OS errors of the other
kinds are raised at the OS boundary (`os.replace`) of a real conversion.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from innon.cli import main
from innon.datasets.convert import (
    SUMMARY_FILE,
    ConversionBusy,
    ConversionStopped,
    ConvertOptions,
    OutputRefused,
    convert_dataset,
)
from innon.datasets.lerobot import DatasetError, LeRobotWriter, list_parts, part_dir
from innon.datasets.locks import HEARTBEAT_S, STALE_AFTER_S, LockHeld, OwnerLock, current_owner, tmp_pid
from innon.datasets.video import VideoSpec
from tests.datasets.convert_fixtures import write_egodex
from tests.datasets.test_convert_faults import dataset_hashes, tree_hashes
from tests.datasets.test_lerobot_format import episode

REPO = Path(__file__).resolve().parents[2]


def all_hashes(root: Path) -> dict[str, str]:
    """Every file under root (including .innon), to show that nothing was touched."""
    import hashlib

    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def leftovers(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if ".tmp" in p.name)


def egodex_source(tmp_path_factory, name: str, frames: int) -> Path:
    """Four synthetic EgoDex episodes of ``frames`` frames each."""
    src = tmp_path_factory.mktemp(name)
    for k in range(4):
        write_egodex(src / "part1" / "t", str(k), n=frames, seed=k)
    return src


@pytest.fixture(scope="module")
def src4(tmp_path_factory) -> Path:
    return egodex_source(tmp_path_factory, "src4", 8)


@pytest.fixture(scope="module")
def reference(src4, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference") / "out"
    convert_dataset("egodex", src4, out, progress=False)
    return out


def cli(args: list[str], timeout: float = 150, **kw) -> subprocess.CompletedProcess:
    """`innon ...` in its own process (and process group, killed whole on a timeout)."""
    p = subprocess.Popen(
        [sys.executable, "-m", "innon.cli", *map(str, args)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        **kw,
    )
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"innon {' '.join(map(str, args))} did not finish in {timeout} s (hung)")
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


# ---------------------------------------------------------------------------------------------- item 9
def test_refuses_a_lerobot_dataset_it_did_not_write(src4, shared_dir, tmp_path):
    sample = shared_dir / "examples" / "lerobot_v3_sample"
    if not sample.is_dir():
        pytest.skip(f"LeRobot sample not found at {sample}")
    out = tmp_path / "copy"
    shutil.copytree(sample, out)
    before = all_hashes(out)
    with pytest.raises(OutputRefused, match="LeRobot dataset that this conversion did not write"):
        convert_dataset("egodex", src4, out, progress=False)
    assert all_hashes(out) == before


def test_refuses_a_demo_dataset_without_innon_folder(src4, tmp_path):
    out = tmp_path / "demo"
    with LeRobotWriter(out) as w:
        for k in range(3):
            w.add_episode(episode(5, "pick", seed=k))
    shutil.rmtree(out / ".innon")
    before = all_hashes(out)
    assert main(["convert", "egodex", str(src4), str(out), "--no-progress"]) == 2
    assert all_hashes(out) == before
    # The writer does not append to it either (it would rewrite the meta files from no parts).
    with pytest.raises(DatasetError, match="did not write"):
        LeRobotWriter(out)
    assert all_hashes(out) == before


def test_the_writer_appends_to_its_own_datasets(tmp_path):
    out = tmp_path / "ds"
    LeRobotWriter(out).close()  # no episode yet: no parts folder, but an assembly record
    for k in range(2):
        with LeRobotWriter(out) as w:
            assert w.add_episode(episode(5, "pick", seed=k)) == k
    assert w.info["total_episodes"] == 2


def test_refuses_parts_without_a_manifest(src4, tmp_path):
    out = tmp_path / "parts_only"
    with LeRobotWriter(out) as w:
        for k in range(2):
            w.add_episode(episode(5, "pick", seed=k))
    before = all_hashes(out)
    with pytest.raises(OutputRefused, match="parts but no conversion manifest"):
        convert_dataset("egodex", src4, out, progress=False)
    assert all_hashes(out) == before


def test_refuses_other_options_and_unrelated_files(src4, reference, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    before = all_hashes(out)
    with pytest.raises(OutputRefused, match="confidence_threshold: 0.5 then, 0.7 now"):
        convert_dataset("egodex", src4, out, opts=ConvertOptions(confidence_threshold=0.7), progress=False)
    assert all_hashes(out) == before
    other = tmp_path / "notes"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(OutputRefused, match=r"is not empty \(notes.txt"):
        convert_dataset("egodex", src4, other, progress=False)
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    # A conversion begun before VideoSpec.fast_decode existed (no such key: the former encoding)
    # resumes with --no-fast-decode and is refused, with that flag named, without it.
    mpath = out / ".innon" / "manifest.json"
    m = json.loads(mpath.read_text())
    assert m["options"]["video"].pop("fast_decode") is True
    mpath.write_text(json.dumps(m))
    older = all_hashes(out)
    with pytest.raises(OutputRefused, match=r"video: .*fast_decode.*--no-fast-decode"):
        convert_dataset("egodex", src4, out, progress=False)
    assert all_hashes(out) == older
    former = ConvertOptions(video=VideoSpec(fast_decode=False))
    assert convert_dataset("egodex", src4, out, opts=former, progress=False)["resumed"] == 4
    m["options"]["video"]["fast_decode"] = True
    mpath.write_text(json.dumps(m))
    # The same options resume; an empty folder is fine.
    assert convert_dataset("egodex", src4, out, progress=False)["resumed"] == 4
    empty = tmp_path / "empty"
    empty.mkdir()
    assert convert_dataset("egodex", src4, empty, limit=1, progress=False)["converted"] == 1


def test_files_it_did_not_write_are_kept(src4, reference, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    mine = out / "data" / "chunk-000" / "file-099.parquet"
    mine.write_bytes(b"the user's own file")
    video = out / "videos" / "observation.images.head" / "chunk-000" / "file-098.mp4"
    video.write_bytes(b"another one")
    shutil.rmtree(part_dir(out, 3))  # episode 3 is redone: the dataset is assembled again
    assert convert_dataset("egodex", src4, out, progress=False)["finalized"]
    assert mine.read_bytes() == b"the user's own file" and video.read_bytes() == b"another one"
    mine.unlink()
    video.unlink()
    assert dataset_hashes(out) == dataset_hashes(reference)


def test_stale_files_it_wrote_are_removed(src4, tmp_path):
    out = tmp_path / "out"
    convert_dataset("egodex", src4, out, progress=False)
    # A part that disappears (its episode now absent): its data and video go with the next assembly.
    shutil.rmtree(part_dir(out, 3))
    convert_dataset("egodex", src4, out, limit=3, progress=False)
    assert not (out / "data" / "chunk-000" / "file-003.parquet").exists()
    assert not (out / "videos" / "observation.images.head" / "chunk-000" / "file-003.mp4").exists()
    assert (out / "data" / "chunk-000" / "file-002.parquet").is_file()


# ---------------------------------------------------------------------------------------------- item 10
@pytest.fixture(scope="module")
def src_long(tmp_path_factory) -> Path:
    """Episodes long enough (60 frames) that a worker is seen writing its part."""
    return egodex_source(tmp_path_factory, "src_long", 60)


class Killer(threading.Thread):
    """SIGKILLs the processes writing part folders (`slot-X.tmp-<pid>`): the first one seen, or
    every one writing `slot`."""

    def __init__(self, out: Path, slot: int | None = None):
        super().__init__(daemon=True)
        self.parts, self.slot = out / ".innon" / "parts", slot
        self.killed: list[int] = []
        self.done = threading.Event()

    def __enter__(self) -> Killer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.done.set()

    def run(self) -> None:
        while not self.done.is_set():
            names = os.listdir(self.parts) if self.parts.is_dir() else []
            for name in names:
                pid = tmp_pid(name)
                if pid is None or pid in self.killed:
                    continue
                if self.slot is not None and not name.startswith(f"slot-{self.slot:09d}."):
                    continue
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    continue
                self.killed.append(pid)
                if self.slot is None:
                    return
            time.sleep(0.002)


@pytest.mark.timeout(240)
def test_a_killed_worker_is_retried_and_the_run_ends(src_long, tmp_path):
    out = tmp_path / "out"
    with Killer(out) as killer:
        r = cli(["convert", "egodex", src_long, out, "--workers", "2", "--no-progress"])
    assert len(killer.killed) == 1, (killer.killed, r.stdout, r.stderr)
    assert r.returncode == 0, r.stderr
    assert "4 of 4 episodes converted" in r.stdout and "dataset assembled" in r.stdout
    assert leftovers(out) == []
    ref = tmp_path / "ref"
    convert_dataset("egodex", src_long, ref, progress=False)
    assert dataset_hashes(out) == dataset_hashes(ref)


@pytest.mark.timeout(240)
def test_an_episode_whose_worker_dies_twice_is_reported(src_long, tmp_path):
    out = tmp_path / "out"
    with Killer(out, slot=1) as killer:
        r = cli(["convert", "egodex", src_long, out, "--workers", "2", "--no-progress"])
    assert len(killer.killed) == 2, (killer.killed, r.stdout, r.stderr)
    assert r.returncode == 0, r.stderr
    report = json.loads((out / SUMMARY_FILE).read_text())
    assert report["converted_episodes"] == 3
    (skip,) = report["skipped"]
    assert skip["episode"] == "part1/t/1.hdf5" and "worker process died twice" in skip["reason"]
    assert list_parts(out) == [0, 2, 3] and leftovers(out) == []


# ---------------------------------------------------------------------------------------------- item 11
@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_environment_error_stops_the_run_resumably(code, src4, reference, tmp_path, monkeypatch):
    out = tmp_path / "out"
    real_replace = os.replace

    def replace(a, b, *args, **kw):  # the OS refuses to put episode 2's part in place
        if Path(b).name == "slot-000000002":
            raise OSError(code, os.strerror(code), str(b))
        return real_replace(a, b, *args, **kw)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(ConversionStopped) as e:
        convert_dataset("egodex", src4, out, progress=False)
    text = str(e.value)
    assert os.strerror(code) in text and errno.errorcode[code] in text and "rerun" in text
    assert "part1/t/2.hdf5" in text
    monkeypatch.undo()
    # Nothing recorded as skipped, no report, no assembly; the episodes before it are kept.
    assert not (out / SUMMARY_FILE).exists() and not list((out / ".innon" / "shards").glob("*.json"))
    assert list_parts(out) == [0, 1] and leftovers(out) == []
    s = convert_dataset("egodex", src4, out, progress=False)
    assert s["resumed"] == 2 and s["converted"] == 4 and not s["skipped"] and s["finalized"]
    assert dataset_hashes(out) == dataset_hashes(reference)


@pytest.mark.timeout(240)
def test_a_full_disk_in_the_workers_stops_the_command(src4, reference, tmp_path):
    """A real kernel error in real workers: files over RLIMIT_FSIZE fail with EFBIG (a part's
    part.json is ~8 KB; everything the main process writes before assembling is smaller than the
    limit)."""
    import resource

    out = tmp_path / "out"

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (7_000, 7_000))

    r = cli(["convert", "egodex", src4, out, "--workers", "2", "--no-progress"], preexec_fn=limit)
    assert r.returncode == 2, (r.stdout, r.stderr)
    last = r.stderr.strip().splitlines()[-1]
    assert "File too large (EFBIG)" in last and "rerun the same command" in last, r.stderr
    assert not (out / SUMMARY_FILE).exists() and list_parts(out) == [] and leftovers(out) == []
    r = cli(["convert", "egodex", src4, out, "--workers", "2", "--no-progress"])
    assert r.returncode == 0 and "4 of 4 episodes converted" in r.stdout, r.stderr
    assert dataset_hashes(out) == dataset_hashes(reference)


def test_a_bad_episode_is_still_skipped(tmp_path):
    """Only environment errors stop the run: an episode's own broken files are skipped as before."""
    src = tmp_path / "src"
    write_egodex(src / "p" / "t", "0", n=8)
    write_egodex(src / "p" / "t", "1", n=8, seed=1)
    (src / "p" / "t" / "1.hdf5").write_bytes(b"\x89HDF\r\n\x1a\n" + b"\x00" * 100)
    s = convert_dataset("egodex", src, tmp_path / "out", progress=False)
    assert s["converted"] == 1 and s["skipped"][0]["key"] == "p/t/1.hdf5"


# ---------------------------------------------------------------------------------------------- item 12
def test_leftovers_of_a_killed_run_are_removed_on_resume(src4, reference, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    before = tree_hashes(out)
    dead = 2**22 + 17  # above the default pid_max: never a live process
    planted = [
        out / ".innon" / "parts" / f"slot-000000001.tmp-{dead}" / ".observation.images.head.mp4.tmp-77",
        out / "videos" / "observation.images.head" / "chunk-000" / f".file-001.mp4.tmp-{dead}",
        out / "data" / "chunk-000" / f".file-002.parquet.tmp-{dead}",
        out / "meta" / f".info.json.tmp-{dead}",
        out / ".innon" / "parts" / "slot-000000000" / f".assigned.json.tmp-{dead}",
        out / ".innon" / "shards" / f".shard-00000-of-00001.json.tmp-{dead}",
    ]
    for p in planted:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"half written")
    shutil.rmtree(part_dir(out, 1))  # as if the run was killed while writing episode 1
    s = convert_dataset("egodex", src4, out, progress=False)
    assert s["resumed"] == 3 and s["finalized"]
    assert leftovers(out) == []
    assert tree_hashes(out) == before


HOLD_LOCK = textwrap.dedent(
    """
    import sys, time
    from innon.datasets.locks import OwnerLock
    OwnerLock(sys.argv[1]).acquire()
    print("locked", flush=True)
    time.sleep(600)
    """
)


def hold(path: Path) -> subprocess.Popen:
    """A real process that takes the lock at `path` and sleeps."""
    p = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(path)], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    assert p.stdout.readline().strip() == "locked"
    return p


def wait_killed(pid: int) -> None:
    """Until the kernel has ended the process (a zombie, not yet reaped, or gone)."""
    for _ in range(500):
        try:
            if Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] in "ZX":
                return
        except (OSError, IndexError):
            return
        time.sleep(0.01)


def test_stale_finalize_lock_after_a_kill_is_broken(src4, reference, tmp_path, capsys):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    lock = out / ".innon" / "finalize.lock"
    holder = hold(lock)
    owner = json.loads(lock.read_text())
    assert owner["pid"] == holder.pid and owner["host"] and owner["started"] <= time.time()
    # While its owner lives, a rerun does not assemble and says who does.
    assert main(["convert", "egodex", str(src4), str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert f"being assembled now by pid {holder.pid}" in text and "waiting for other shards" not in text
    assert lock.is_file()
    holder.kill()  # SIGKILL while "assembling": the lock stays behind (a zombie until reaped)
    wait_killed(holder.pid)
    assert main(["convert", "egodex", str(src4), str(out), "--no-progress"]) == 0
    assert "dataset assembled" in capsys.readouterr().out
    holder.wait()
    assert not lock.exists() and leftovers(out) == []


def test_legacy_directory_lock_is_broken(src4, reference, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    (out / ".innon" / "finalize.lock").mkdir()  # innon before owner records: an empty folder
    assert convert_dataset("egodex", src4, out, progress=False)["finalized"]
    assert not (out / ".innon" / "finalize.lock").exists()


def test_lock_owners_checked(tmp_path):
    path = tmp_path / "x.lock"
    # Another host cannot be checked from here: held, naming the owner.
    path.write_text(json.dumps({"pid": 1, "host": "elsewhere.invalid", "started": 0, "proc_start": None}))
    with pytest.raises(LockHeld, match="pid 1 on elsewhere.invalid"):
        OwnerLock(path).acquire()
    # Our own pid with another process start time: the pid was reused, the owner is gone.
    me = current_owner()
    path.write_text(json.dumps({**me, "proc_start": (me["proc_start"] or 0) + 1}))
    with OwnerLock(path) as lk:
        assert json.loads(path.read_text()) == lk.owner
        with pytest.raises(LockHeld):  # held by a live owner (this process)
            OwnerLock(path).acquire()
    assert not path.exists()


def test_a_killed_assembler_on_another_host_does_not_block(src4, reference, tmp_path, capsys):
    """A job on another node (shared storage) took the finalize lock and was killed: its pid cannot
    be checked from here, but its heartbeat stops, and the next run breaks the lock after
    STALE_AFTER_S (measured on the file system's clock)."""
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    lock = out / ".innon" / "finalize.lock"
    lock.write_text(json.dumps({**current_owner(HEARTBEAT_S), "host": "node-17.invalid"}))
    assert main(["convert", "egodex", str(src4), str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "being assembled now by pid" in text and "on node-17.invalid" in text and "last heartbeat" in text
    assert lock.is_file()
    old = time.time() - STALE_AFTER_S - 5  # the job died that long ago
    os.utime(lock, (old, old))
    assert main(["convert", "egodex", str(src4), str(out), "--no-progress"]) == 0
    assert "dataset assembled" in capsys.readouterr().out
    assert not lock.exists() and leftovers(out) == []
    assert dataset_hashes(out) == dataset_hashes(reference)


def test_a_lock_holder_heartbeats(tmp_path):
    path = tmp_path / "x.lock"
    with OwnerLock(path, heartbeat_s=0.05) as lk:
        assert lk.owner["heartbeat_s"] == 0.05 and json.loads(path.read_text()) == lk.owner
        old = time.time() - 1000
        os.utime(path, (old, old))
        deadline = time.time() + 10
        while time.time() - path.stat().st_mtime > 100 and time.time() < deadline:
            time.sleep(0.02)
        assert time.time() - path.stat().st_mtime < 100  # touched again by the holder's thread
        # Seen from another host the lock is alive; once the holder stops touching it, it is not.
        remote = {**lk.owner, "host": "elsewhere.invalid"}
        path.write_text(json.dumps(remote))
        with pytest.raises(LockHeld, match=r"elsewhere.invalid.*last heartbeat \d+ s ago"):
            OwnerLock(path).acquire()
    path.write_text(json.dumps(remote))
    os.utime(path, (old, old))
    with OwnerLock(path) as other:
        assert json.loads(path.read_text()) == other.owner
    assert not path.exists()


def test_the_same_shard_twice_is_refused(src4, reference, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(reference, out)
    holder = hold(out / ".innon" / "locks" / "shard-00000-of-00001.lock")
    try:
        with pytest.raises(ConversionBusy, match=f"being converted by pid {holder.pid}"):
            convert_dataset("egodex", src4, out, progress=False)
    finally:
        holder.kill()
        holder.wait()
    assert convert_dataset("egodex", src4, out, progress=False)["resumed"] == 4


def test_no_fast_decode_writes_the_former_encoding(src4, tmp_path):
    out = tmp_path / "former"
    assert (
        main(["convert", "egodex", str(src4), str(out), "--no-progress", "--limit", "1", "--no-fast-decode"])
        == 0
    )
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.head"]["info"]["video.fast_decode"] == 0
    video = next((out / "videos").rglob("*.mp4")).read_bytes()
    assert b"cabac=1" in video and b"deblock=1" in video
