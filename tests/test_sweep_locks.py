"""A killed sweep takes its workers with it; one sweep per directory; points in use.

The kill test runs real workers (N = 32, two points long enough that a worker left
running would outlive the sweep by far more than the bound checked); the rest uses
the in-process fakes of test_sweep or plain processes without Taichi.
"""

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from activegran import sweep

from .test_sweep import TINY, _FakeSimulation, _InProcessExecutor, leftovers, rows_by_id, write_sweep

ROOT = Path(__file__).resolve().parent.parent
LINUX_PROC = Path("/proc/self/stat").exists()
GONE_WITHIN_S = 15.0   # generous: the workers end within about a second

# two points, one group each, about half a minute of stepping per worker on this machine
LONG = """
[sweep]
batch = 1

[base]
"system.particles" = 32
"preparation.duration" = 1.0

[base.run]
strain = 8.0
transient_strain = 0.1
observable_interval = 0.05

[grid]
"flow.inertial_number" = [0.2]
"flow.activity" = [0.0, 0.5]
"""

# TINY without the A = 0.5 that _FakeSimulation makes fail
GOOD = TINY.replace('"flow.activity" = [0.0, 0.5]', '"flow.activity" = [0.0, 0.25]')


def _stat(pid: int) -> list[str] | None:
    """Fields of /proc/<pid>/stat after the command name (state first), None if gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text[text.rindex(")") + 2:].split()


def _children(pid: int) -> dict[int, tuple[str, str]]:
    """``{child pid: (start time, command line)}`` of the live children of ``pid``."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        fields = _stat(int(entry))
        if fields is None or int(fields[1]) != pid or fields[0] == "Z":
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        out[int(entry)] = (fields[19], cmd)
    return out


def _alive(pid: int, start: str) -> bool:
    """The process ``pid`` that started at ``start`` is still there (not a zombie)."""
    fields = _stat(pid)
    return fields is not None and fields[19] == start and fields[0] != "Z"


def _survivors(procs: dict[int, tuple[str, str]], within: float) -> dict[int, str]:
    deadline = time.monotonic() + within
    while True:
        left = {pid: cmd for pid, (start, cmd) in procs.items() if _alive(pid, start)}
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.2)


def _end(procs: dict[int, tuple[str, str]]):
    """SIGKILL whichever of these (started by this test) are still there."""
    for pid, (start, _) in procs.items():
        if _alive(pid, start):
            os.kill(pid, signal.SIGKILL)


# --------------------------------------------------------------------------- parent death
@pytest.mark.slow
@pytest.mark.skipif(not LINUX_PROC, reason="finds the worker processes in /proc (Linux)")
def test_killed_sweep_takes_its_workers_and_the_rerun_finishes_each_point_once(tmp_path):
    path = write_sweep(tmp_path, LONG)
    s = sweep.load(path)
    assert len(s.points) == 2
    d = tmp_path / "run"
    cmd = [sys.executable, "-m", "activegran.sweep", str(path), str(d),
           "--workers", "2", "--threads", "1", "-q"]
    with open(tmp_path / "sweep.log", "wb") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    workers, started = {}, {}
    try:
        deadline = time.monotonic() + 300
        parts = []
        while len(parts) < 2 or len(workers) < 2:   # both workers are writing their points
            assert proc.poll() is None, (tmp_path / "sweep.log").read_text()
            assert time.monotonic() < deadline, "the two workers did not start in 300 s"
            time.sleep(0.2)
            parts = list((d / "points").glob("*.h5.part")) if (d / "points").exists() else []
            workers = {pid: v for pid, v in _children(proc.pid).items() if "spawn_main" in v[1]}
        started = _children(proc.pid)       # the workers and multiprocessing's helper
        assert set(workers) <= set(started)
        os.kill(proc.pid, signal.SIGKILL)   # the sweep alone, not its process group
        proc.wait()
        left = _survivors(started, GONE_WITHIN_S)
        assert not left, f"outlived the killed sweep by {GONE_WITHIN_S:.0f} s: {left}"
    finally:
        proc.kill()
        proc.wait()
        _end(started or workers)
    assert not list((d / "points").glob("*.h5")), "a point finished: the kill came too late"
    messages = []
    opts = sweep.resolve_options(s.options, workers=2, threads=1)
    report = sweep.run(s, d, options=opts, progress=False, log=messages.append)
    assert report.ok and not report.failed and not report.in_use and not report.set_aside, messages
    assert report.already_done == 0 and sorted(report.completed) == sorted(p.id for p in s.points)
    # the killed sweep's lock was taken over, with a note naming it
    assert len(report.notes) == 1 and f"pid {proc.pid} on {socket.gethostname()}" in report.notes[0]
    assert set(rows_by_id(d)) == {p.id for p in s.points}   # each point once in the index
    assert leftovers(d) == []   # no .part, .ckpt, .lock, .failed-N or .corrupt-N
    assert (d / ".sweep.lock").read_text() == ""   # released


ORPHAN_SCRIPT = """
import os, signal, sys, time, types, multiprocessing
from activegran.sweep import executors

class NoThread:
    def __init__(self, *a, **k): pass
    def start(self): pass

def orphan(parent, mode):
    if mode == "watchdog":      # as where there is no parent-death signal
        executors._parent_death_signal = lambda: False
    elif mode == "signal":      # the kernel's signal alone
        executors.threading = types.SimpleNamespace(Thread=NoThread)
    executors._watch_parent(parent)
    while True:                 # nothing else ends this process
        time.sleep(0.1)

if __name__ == "__main__":
    p = multiprocessing.get_context("spawn").Process(target=orphan, args=(os.getpid(), sys.argv[1]))
    p.start()
    print(p.pid, flush=True)
    time.sleep(2.0)             # the child is up and watching
    os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.skipif(not LINUX_PROC, reason="checks the orphan's pid in /proc (Linux)")
@pytest.mark.parametrize("mode", ["watchdog", "signal"])
def test_each_parent_death_mechanism_ends_an_orphan_alone(tmp_path, mode):
    """The watchdog (what other systems have) and Linux's parent-death signal, each alone."""
    script = tmp_path / "orphan.py"
    script.write_text(ORPHAN_SCRIPT)
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    out = tmp_path / "out.txt"
    with open(out, "w") as fh:   # a file, not a pipe the orphan would keep open
        run = subprocess.run([sys.executable, str(script), mode], stdout=fh,
                             stderr=subprocess.STDOUT, timeout=120, env=env, cwd=tmp_path)
    assert run.returncode == -signal.SIGKILL, out.read_text()
    pid = int(out.read_text().split()[0])
    fields = _stat(pid)
    child = {pid: (fields[19], "orphan")} if fields else {}
    try:
        assert not _survivors(child, GONE_WITHIN_S), f"the orphan {pid} ({mode}) is still running"
    finally:
        _end(child)


# --------------------------------------------------------------------------- directory lock
HOLDER_SCRIPT = """
import sys, time
from pathlib import Path
from activegran import sweep
with sweep._lock(Path(sys.argv[1])):
    print("held", flush=True)
    time.sleep(120)
"""


def test_second_sweep_names_the_holder_in_one_line(tmp_path):
    d = tmp_path / "run"
    d.mkdir()
    path = write_sweep(tmp_path, GOOD)
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    holder = subprocess.Popen([sys.executable, "-c", HOLDER_SCRIPT, str(d)],
                              stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert holder.stdout.readline().strip() == "held"
        rc = subprocess.run([sys.executable, "-m", "activegran.cli", "sweep", str(path), str(d),
                             "-q"], capture_output=True, text=True, env=env, timeout=120)
    finally:
        holder.kill()
        holder.wait()
    assert rc.returncode == 2
    err = rc.stderr.strip()
    assert err.count("\n") == 0, err
    assert f"held by another sweep (pid {holder.pid} on {socket.gethostname()} since " in err, err
    assert "wait for it to end" in err
    assert not (d / "points").exists() or not any((d / "points").iterdir())  # nothing touched
    # the holder was killed: the lock file still names it (stale now: taken over, test below)
    text = (d / ".sweep.lock").read_text()
    assert text.startswith(f"pid={holder.pid} host={socket.gethostname()} since=")


def test_stale_lock_taken_over_with_a_note_and_held_while_running(tmp_path, monkeypatch):
    import activegran.simulation

    monkeypatch.setattr(activegran.simulation, "Simulation", _FakeSimulation)
    seen = []

    class Watching(_InProcessExecutor):
        def run(self, fn, tasks):
            seen.append((d / ".sweep.lock").read_text())
            with pytest.raises(sweep.SweepError, match="held by another sweep"):
                with sweep._lock(d):   # another open file: conflicts as another process would
                    pass
            yield from super().run(fn, tasks)

    monkeypatch.setattr(sweep.runner, "_make_executor", lambda *a: Watching())
    s = sweep.load(write_sweep(tmp_path, GOOD))
    d = tmp_path / "run"
    d.mkdir()
    (d / ".sweep.lock").write_text("pid=999999 host=gone.example since=2026-01-01T00:00:00Z\n")
    messages = []
    report = sweep.run(s, d, options=sweep.resolve_options(s.options, workers=1), progress=False,
                       log=messages.append)
    assert report.ok and len(report.completed) == 4
    note = "note: took over {} from a sweep that is gone (pid 999999 on gone.example since " \
           "2026-01-01T00:00:00Z)".format(d / ".sweep.lock")
    assert report.notes == [note] and note in messages
    assert len(seen) == 1 and seen[0].startswith(f"pid={os.getpid()} host={socket.gethostname()} "
                                                 "since=")
    assert (d / ".sweep.lock").read_text() == ""
    # a lock left empty (a sweep that ended) is taken without a note
    again = sweep.run(s, d, progress=False, log=messages.append)
    assert again.ok and again.notes == []


# --------------------------------------------------------------------------- points in use
def test_lock_taken_is_the_file_at_its_path(tmp_path, monkeypatch):
    """A lock file removed (by its holder, or as stale) between our open and our flock
    is not ours: the lock is taken again on the file now at the path."""
    import fcntl

    path = tmp_path / "group-x.lock"
    real = fcntl.flock
    calls = []

    def flock(fd, op):
        if not calls:   # another process removes it just now (and makes a new one)
            path.unlink()
            path.write_text("")
        calls.append(op)
        return real(fd, op)

    monkeypatch.setattr(fcntl, "flock", flock)
    fd = sweep._take(path, "mine\n", 0.0)
    try:
        assert len(calls) == 2 and os.fstat(fd).st_ino == os.stat(path).st_ino
        assert path.read_text() == "mine\n"
    finally:
        os.close(fd)


def _hold(points_dir: Path, ids: list[str]) -> tuple[Path, int]:
    """Hold a group lock as another process's worker would (another open file conflicts)."""
    points_dir.mkdir(parents=True, exist_ok=True)
    path = sweep.group_lock(points_dir, ids)
    fd = sweep._take(path, f"pid=4242 host=elsewhere since=x points={','.join(ids)}\n", 0.0)
    assert fd is not None
    return path, fd


class _CheckpointingSimulation(_FakeSimulation):
    @classmethod
    def from_checkpoint(cls, path, threads=None):
        raise ValueError(f"{path}: not a checkpoint")   # as the real one says of garbage


def test_point_another_process_runs_is_in_use_not_failed(tmp_path, monkeypatch, capsys):
    import activegran.simulation

    monkeypatch.setattr(activegran.simulation, "Simulation", _CheckpointingSimulation)
    monkeypatch.setattr(sweep.runner, "_make_executor", lambda *a: _InProcessExecutor())
    s = sweep.load(write_sweep(tmp_path, GOOD))
    d = tmp_path / "run"
    points = d / "points"
    busy = s.points[0].id
    # another sweep file's group (batched with a point of its own), killed sweep's worker
    group = [busy, "I0.9_A0_000000000000"]
    lock, fd = _hold(points, group)
    # what its (live) writer has there: a partial file and a checkpoint
    part = points / f"{busy}.h5.part"
    ckpt = sweep.group_checkpoint(points, group)
    part.write_bytes(b"being written")
    ckpt.write_bytes(b"its checkpoint")
    messages = []
    opts = sweep.resolve_options(s.options, workers=1, batch=1)
    try:
        report = sweep.run(s, d, options=opts, progress=False, log=messages.append)
        assert not report.failed and list(report.in_use) == [busy]
        assert "pid 4242 on elsewhere" in report.in_use[busy]
        assert sorted(report.completed) == sorted(p.id for p in s.points[1:])
        assert not report.ok and "1 in use by another process" in report.line()
        said = [m for m in messages if busy in m]
        assert len(said) == 1 and said[0].startswith(f"IN USE {busy}: in use") and "\n" not in said[0]
        assert not any(m.startswith("FAILED") for m in messages)
        # its files are the other process's: left as they were, no .failed-N
        assert part.read_bytes() == b"being written" and ckpt.read_bytes() == b"its checkpoint"
        assert lock.exists() and not list(points.glob("*.failed-*"))
        assert busy not in rows_by_id(d)
        assert sweep._dry_run(s, d, opts, sweep.DEFAULT_RATE) == 0
        states = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
        assert states[busy].endswith("  in use (pid 4242 on elsewhere since x)")
    finally:
        os.close(fd)   # its holder ends (killed: the lock file stays behind, free)
    again = sweep.run(s, d, options=opts, progress=False, log=messages.append)
    assert again.ok and again.completed == [busy] and not again.in_use
    assert leftovers(d) == []   # the dead holder's lock, part and checkpoint cleared


def test_sweep_waits_for_groups_still_ending_on_this_host(tmp_path, monkeypatch):
    """Re-run at once: the killed sweep's workers (this host) end within seconds; wait."""
    import threading

    import activegran.simulation

    monkeypatch.setattr(activegran.simulation, "Simulation", _CheckpointingSimulation)
    monkeypatch.setattr(sweep.runner, "_make_executor", lambda *a: _InProcessExecutor())
    s = sweep.load(write_sweep(tmp_path, GOOD))
    d = tmp_path / "run"
    busy = s.points[0].id
    path = sweep.group_lock(d / "points", [busy])
    (d / "points").mkdir(parents=True)
    here = socket.gethostname()
    fd = sweep._take(path, f"pid=4242 host={here} since=x points={busy}\n", 0.0)
    ends = threading.Timer(1.5, os.close, (fd,))   # the orphan ends 1.5 s from now
    ends.start()
    messages = []
    try:
        t0 = time.monotonic()
        report = sweep.run(s, d, progress=False, log=messages.append)
        waited = time.monotonic() - t0
    finally:
        ends.join()
    assert report.ok and busy in report.completed and not report.in_use, messages
    assert waited >= 1.5
    said = [m for m in messages if m.startswith("waiting up to")]
    assert len(said) == 1 and "pid 4242" in said[0]


def test_worker_leaves_alone_a_point_another_group_holds(tmp_path, monkeypatch):
    import activegran.simulation

    monkeypatch.setattr(activegran.simulation, "Simulation", _FakeSimulation)
    monkeypatch.setattr(sweep.worker, "CLAIM_WAIT_S", 0.2)
    s = sweep.load(write_sweep(tmp_path, GOOD))
    points = tmp_path / "points"
    a, b = s.points[0], s.points[1]
    specs = [(a.id, a.toml), (b.id, b.toml)]
    lock, fd = _hold(points, [a.id])
    part = points / f"{a.id}.h5.part"
    part.write_bytes(b"being written")
    try:
        results = {r["id"]: r for r in sweep.run_group(str(points), specs)}
        assert results[a.id]["in_use"] and not results[a.id]["ok"]
        assert "pid 4242 on elsewhere" in results[a.id]["message"]
        assert results[b.id]["ok"] and (points / f"{b.id}.h5").exists()
        assert part.read_bytes() == b"being written" and not (points / f"{a.id}.h5").exists()
        os.close(fd)
        lock2, fd = _hold(points, [a.id, b.id])   # the very same group runs elsewhere
        (points / f"{b.id}.h5").unlink()
        results = sweep.run_group(str(points), specs)
        assert [r["in_use"] for r in results] == [True, True]
        assert not (points / f"{b.id}.h5").exists()
    finally:
        os.close(fd)
    # nothing held: the worker removes its own lock when done
    assert all(r["ok"] for r in sweep.run_group(str(points), specs))
    assert [p.name for p in points.glob("group-*.lock")] == [lock.name]  # the dead holder's
    assert lock2 != lock


class _ReopeningSimulation(_FakeSimulation):
    """Resumes into its run files, as a Simulation continuing from a checkpoint does."""

    def run(self, outputs, checkpoint=None, checkpoint_every=0.0):
        from activegran import io

        for out in outputs:
            io.RunWriter.reopen(out, {}).close()
        return super().run(outputs, checkpoint, checkpoint_every)


@pytest.mark.skipif(os.environ.get("HDF5_USE_FILE_LOCKING", "").upper() == "FALSE",
                    reason="HDF5 file locking is off: an open file cannot be seen")
def test_run_file_open_for_writing_elsewhere_is_in_use_not_failed(tmp_path, monkeypatch):
    import numpy as np

    import activegran.simulation
    from activegran import io

    monkeypatch.setattr(activegran.simulation, "Simulation", _ReopeningSimulation)
    s = sweep.load(write_sweep(tmp_path, GOOD))
    points = tmp_path / "points"
    points.mkdir()
    p = s.points[0]
    part = points / f"{p.id}.h5.part"
    io.RunWriter(part, p.toml, 1, np.ones(2), np.ones(2)).close()
    writer = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent("""
            import sys, time, h5py
            f = h5py.File(sys.argv[1], "r+")
            print("open", flush=True)
            time.sleep(120)
        """), str(part)], stdout=subprocess.PIPE, text=True)
    try:
        assert writer.stdout.readline().strip() == "open"
        before = part.read_bytes()   # as the writer has it (HDF5 marks it open for writing)
        for specs in ([(p.id, p.toml)], [(p.id, p.toml), (s.points[1].id, s.points[1].toml)]):
            results = sweep.run_group(str(points), specs)
            assert all(r["in_use"] and not r["ok"] for r in results), results
            assert "another process has its run file open" in results[0]["message"]
            assert part.read_bytes() == before and not list(points.glob("*.failed-*"))
    finally:
        writer.kill()
        writer.wait()


def test_leftovers_of_points_not_in_the_sweep_are_kept_and_named(tmp_path):
    """A killed sweep's partial files and checkpoints are removed when their points are this
    sweep's (they are redone), kept when they are not: another sweep file's, or one written by
    an activegran whose configs had other keys (a new config key changes every point's id)."""
    import json

    import h5py

    from activegran.sweep.runner import _clear_stale

    s = sweep.load(write_sweep(tmp_path, GOOD))
    points = tmp_path / "points"
    points.mkdir()
    a, b = s.points[0], s.points[1]

    def checkpoint(name, tomls):
        with h5py.File(points / name, "w") as f:
            f.attrs["configs"] = json.dumps(tomls)
        return points / name

    redone = [points / f"{a.id}.h5.part", checkpoint("group-000000000000.ckpt", [a.toml, b.toml])]
    redone[0].write_bytes(b"an earlier grouping's")
    damaged = points / "group-111111111111.ckpt"
    damaged.write_bytes(b"not hdf5")
    (points / "x.h5.tmp").write_bytes(b"")
    other = a.toml + "\n# another activegran's config\n"
    foreign = [points / "I0.1_A0_0123456789ab.h5.part",
               checkpoint("group-222222222222.ckpt", [other])]
    foreign[0].write_bytes(b"another sweep's point")
    kept = _clear_stale(points, [[a, b]], {}, {p.id for p in s.points})
    assert sorted(kept) == sorted(f.name for f in foreign)
    assert all(f.exists() for f in foreign)
    assert not any(f.exists() for f in [*redone, damaged, points / "x.h5.tmp"])
