"""Lock files that name their owner, and the leftovers of killed writers.

A lock is a small JSON file `{"pid", "host", "started", "proc_start"}` created atomically (written
under a temporary name, then hard-linked into place, which fails if the lock exists). A lock whose
owner is gone is broken: same host and the process no longer exists, is a zombie, or its pid was
reused by a process that started later. An owner on another host cannot be checked from here: the
lock is then reported as held, naming the owner, so whoever knows that job is dead can remove it.

Temporary files of the writers are named `<name>.tmp-<pid>`; `remove_temporaries` deletes those
left by processes that were killed (see the callers for who may remove what, and when).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import socket
import time
from pathlib import Path
from typing import Any

# A lock file that cannot be read is being created (a few microseconds) or was left by a crash:
# after this long it counts as stale.
UNREADABLE_GRACE_S = 60.0


class LockHeld(RuntimeError):
    """The lock is held by another live process (or one on another host that cannot be checked)."""

    def __init__(self, path: Path, owner: dict | None):
        self.path, self.owner = Path(path), owner
        super().__init__(f"{path} is held by {describe_owner(owner)}")


def describe_owner(owner: dict | None) -> str:
    if not owner:
        return "an unknown owner (no owner recorded)"
    started = owner.get("started")
    when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(started)) if started else "?"
    return f"pid {owner.get('pid')} on {owner.get('host')} (since {when})"


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """(state letter, start time in clock ticks since boot) of a process, from /proc (Linux)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # The command name (field 2) may contain spaces and parentheses: split after the last ')'.
    fields = text[text.rindex(")") + 2 :].split()
    return fields[0], int(fields[19])


# Set by a job of a cluster scheduler (innon.datasets.engines): its locks name the job, so that the
# driver that saw the job die may break them from another host.
JOB_ENV = "INNON_JOB_ID"


def current_owner() -> dict[str, Any]:
    stat = _proc_stat(os.getpid())
    owner = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": time.time(),
        "proc_start": stat[1] if stat else None,
    }
    if os.environ.get(JOB_ENV):
        owner["job"] = os.environ[JOB_ENV]
    return owner


def owner_alive(owner: dict) -> bool | None:
    """Whether the owning process still runs: True/False on this host, None on another host."""
    if owner.get("host") != socket.gethostname():
        return None
    pid = int(owner.get("pid", -1))
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, belongs to another user
    stat = _proc_stat(pid)
    if stat is None:
        return True  # no /proc: the pid exists, that is all we can tell
    state, start = stat
    if state in ("Z", "X"):
        return False  # killed, not yet reaped by its parent
    recorded = owner.get("proc_start")
    return recorded is None or int(recorded) == start


class OwnerLock:
    """An exclusive lock at `path` naming its owner; a lock of a dead owner is broken on acquire.

    >>> with OwnerLock(root / ".innon" / "finalize.lock"):
    ...     ...   # raises LockHeld if a live process holds it
    """

    def __init__(self, path):
        self.path = Path(path)
        self.owner: dict | None = None

    def read_owner(self) -> dict | None:
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None

    def _create(self) -> bool:
        owner = current_owner()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        tmp.write_text(json.dumps(owner))
        try:
            os.link(tmp, self.path)
        except FileExistsError:
            return False
        except OSError as e:
            if e.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK):
                raise
            # A filesystem without hard links: exclusive create (content written right after).
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                return False
            with os.fdopen(fd, "w") as fh:
                fh.write(json.dumps(owner))
        finally:
            tmp.unlink(missing_ok=True)
        self.owner = owner
        return True

    def _stale(self) -> tuple[bool, dict | None]:
        """(is the existing lock stale, its owner)."""
        if self.path.is_dir():
            # innon before owner records locked with an empty directory: no owner to check.
            return not any(self.path.iterdir()), None
        owner = self.read_owner()
        if owner is None:
            try:
                age = time.time() - self.path.stat().st_mtime
            except FileNotFoundError:
                return True, None
            return age > UNREADABLE_GRACE_S, None
        return owner_alive(owner) is False, owner

    def _break(self, owner: dict | None) -> None:
        """Remove a stale lock; rename first so that two breakers cannot remove a fresh lock."""
        if self.path.is_dir():
            shutil.rmtree(self.path, ignore_errors=True)
            return
        moved = self.path.with_name(f".{self.path.name}.broken-{os.getpid()}")
        try:
            os.replace(self.path, moved)
        except FileNotFoundError:
            return
        try:
            now = json.loads(moved.read_text())
        except (OSError, ValueError):
            now = None
        if now != owner:  # someone else broke it and took it meanwhile: give it back
            try:
                os.link(moved, self.path)
            except OSError:
                pass
        moved.unlink(missing_ok=True)

    def acquire(self) -> OwnerLock:
        for _ in range(5):
            if self._create():
                return self
            stale, owner = self._stale()
            if not stale:
                raise LockHeld(self.path, owner)
            self._break(owner)
        raise LockHeld(self.path, self.read_owner())

    def release(self) -> None:
        if self.owner is not None and self.read_owner() == self.owner:
            self.path.unlink(missing_ok=True)
        self.owner = None

    def __enter__(self) -> OwnerLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def break_lock_of_job(path, job: str) -> bool:
    """Remove the lock at `path` if its owner is the scheduler job `job`, which the caller knows is
    dead (its scheduler said so): a lock on another host cannot be checked otherwise. -> removed."""
    lock = OwnerLock(path)
    owner = lock.read_owner()
    if not owner or owner.get("job") != job:
        return False
    lock._break(owner)  # noqa: SLF001 (same module)
    return not lock.path.exists() or lock.read_owner() != owner


def tmp_pid(name: str) -> int | None:
    """The pid of a writer's temporary name `...tmp-<pid>`, or None."""
    head, sep, pid = name.rpartition(".tmp-")
    return int(pid) if sep and head and pid.isdigit() else None


def remove_temporaries(paths) -> int:
    """Delete the given temporary files/folders (leftovers of killed writers). Returns how many."""
    n = 0
    for p in paths:
        p = Path(p)
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        n += 1
    return n
