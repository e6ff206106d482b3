"""Who runs what: the sweep's directory lock and the group locks (module docstring of
:mod:`activegran.sweep`).

``DIR/.sweep.lock``: one sweep per directory (:func:`_lock`).  ``points/group-<hash>.lock``:
held by the process running that group, naming its pid, host and points
(:func:`_take`, :func:`held_groups`, :func:`points_in_use`).  Both are ``flock``-s:
they go with their process however it ends.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import socket
import time
from pathlib import Path

from .spec import SweepError

LOCK_NAME = ".sweep.lock"
IN_USE_WAIT_S = 15.0  # a sweep waits this long for groups other processes here still run


def _holder_line() -> str:
    """Who holds a lock: ``pid=<pid> host=<host> since=<UTC time>``."""
    since = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return f"pid={os.getpid()} host={socket.gethostname()} since={since}"


def _parse_holder(text: str) -> dict:
    holder = {}
    for token in text.split():
        key, sep, value = token.partition("=")
        if sep:
            holder[key] = value
        elif token.isdigit() and "pid" not in holder:   # an older lock file: its pid alone
            holder["pid"] = token
    return holder


def _describe(holder: dict) -> str:
    if not holder.get("pid"):
        return "a process that has not written its pid yet"
    text = f"pid {holder['pid']}"
    if holder.get("host"):
        text += f" on {holder['host']}"
    if holder.get("since"):
        text += f" since {holder['since']}"
    return text


def _busy(exc: OSError) -> bool:
    return exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)


def _read_fd(fd: int) -> str:
    return os.pread(fd, max(os.fstat(fd).st_size, 1), 0).decode(errors="replace")


@contextlib.contextmanager
def _lock(directory: Path):
    """Hold ``DIR/.sweep.lock`` (an exclusive flock) for one sweep; yields a note or None.

    The file says who holds it (``pid=... host=... since=...``) and is emptied when
    the sweep ends; the flock goes with the holder's process however it ends, so a
    lock found free but not empty is a killed sweep's: taken over, with a note.
    """
    import fcntl

    path = directory / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise SweepError(f"cannot open the sweep lock {path}: {exc.strerror}") from None
    held = False
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if not _busy(exc):
                raise SweepError(f"cannot lock {path}: {exc.strerror} (a file system without "
                                 "flock?): put the sweep directory on one that has it") from None
            holder = _describe(_parse_holder(_read_fd(fd)))
            raise SweepError(f"{directory} is held by another sweep ({holder}; lock {path}): "
                             "wait for it to end, or stop it") from None
        held = True
        previous = _read_fd(fd).strip()
        note = None
        if previous:
            note = (f"note: took over {path} from a sweep that is gone "
                    f"({_describe(_parse_holder(previous))})")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{_holder_line()}\n".encode(), 0)
        yield note
    finally:
        if held:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
        os.close(fd)


def group_checkpoint(points_dir, point_ids) -> Path:
    """The checkpoint file of the group made of exactly these points."""
    digest = hashlib.sha256("\n".join(sorted(point_ids)).encode()).hexdigest()[:12]
    return Path(points_dir) / f"group-{digest}.ckpt"


def group_lock(points_dir, point_ids) -> Path:
    """The lock file of the group made of exactly these points (held while it runs)."""
    return group_checkpoint(points_dir, point_ids).with_suffix(".lock")


def _take(path: Path, content: str, wait: float) -> int | None:
    """An exclusive flock on ``path`` (created if need be) that now holds ``content``:
    its fd, or None when another process holds it still after ``wait`` seconds."""
    import fcntl

    deadline = time.monotonic() + wait
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if not _busy(exc):
                raise
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)
            continue
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:   # removed (as stale) between our open and our flock: again
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.pwrite(fd, content.encode(), 0)
        return fd


def _drop(path: Path, fd: int):
    """Remove a lock file we hold, then let it go (whoever opened it meanwhile sees it gone)."""
    try:
        path.unlink(missing_ok=True)
    finally:
        os.close(fd)


def held_groups(points_dir, skip=()) -> dict[Path, dict]:
    """The group locks in ``points_dir`` that a live process holds: ``{path: holder}``,
    holder being ``{"pid", "host", "since", "points"}`` (points: a comma-separated list)."""
    import fcntl

    held = {}
    for path in sorted(Path(points_dir).glob("group-*.lock")):
        if path in skip:
            continue
        try:
            fd = os.open(path, os.O_RDONLY)
        except FileNotFoundError:
            continue
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError as exc:
                if not _busy(exc):
                    raise
                held[path] = _parse_holder(_read_fd(fd))
        finally:
            os.close(fd)   # and with it our shared lock, if we got one
    return held


def points_in_use(points_dir, skip=()) -> dict[str, dict]:
    """``{point_id: holder}`` of the points that another process's group is running."""
    return {pid: holder for holder in held_groups(points_dir, skip).values()
            for pid in holder.get("points", "").split(",") if pid}


def _held_after_wait(points_dir: Path, out) -> dict[Path, dict]:
    """:func:`held_groups`, after waiting up to ``IN_USE_WAIT_S`` for those held by
    processes of this host (the workers of a sweep killed just now end within seconds)."""
    held = held_groups(points_dir)
    here = socket.gethostname()
    local = [h for h in held.values() if h.get("host") == here]
    if local:
        pids = ", ".join(sorted({h.get("pid", "?") for h in local}))
        out.say(f"waiting up to {IN_USE_WAIT_S:.0f} s for {len(local)} group(s) that other "
                f"processes of this host still run (pid {pids}; a killed sweep's workers end)")
        deadline = time.monotonic() + IN_USE_WAIT_S
        while time.monotonic() < deadline:
            time.sleep(0.25)
            held = held_groups(points_dir)
            if not any(h.get("host") == here for h in held.values()):
                break
    return held


def _in_use(pid: str, holder: dict) -> dict:
    return dict(id=pid, ok=False, in_use=True, seconds=0.0,
                message=f"in use: another process is writing it ({_describe(holder)})")
