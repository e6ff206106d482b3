"""Faults provoked for real: killed workers, a full disk, a system that blows up in a batch."""

import os
import signal
import subprocess
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from activegran import io, sweep
from activegran.checkpoint import describe
from activegran.config import load
from activegran.frame import Box
from activegran.simulation import Simulation, SimulationError
from activegran.sweep.executors import LocalExecutor

from .test_sweep import TINY, rows_by_id, write_sweep


def _task(kind, value):
    """Runs in a spawned worker."""
    if kind == "kill":
        time.sleep(0.2)
        os.kill(os.getpid(), signal.SIGKILL)
    if kind == "raise":
        raise RuntimeError(f"bad value {value}\nsecond line")
    time.sleep(0.3)
    return value * 2


def test_a_killed_worker_fails_only_its_own_task():
    tasks = [("ok", 1), ("kill", 2), ("ok", 3), ("raise", 4), ("ok", 5)]
    got = {k: (result, error) for k, result, error in LocalExecutor(2).run(_task, tasks)}
    assert sorted(got) == [0, 1, 2, 3, 4]
    assert [got[k][0] for k in (0, 2, 4)] == [2, 6, 10]
    assert got[1][0] is None and "killed by SIGKILL" in got[1][1]
    assert got[3] == (None, "RuntimeError: bad value 4")


def _frame_arrays(n):
    rng = np.random.default_rng(0)
    return dict(position=rng.random((n, 2)), velocity=rng.random((n, 2)), theta=rng.random(n),
                omega=rng.random(n), delta_z=rng.random(n), contact_count=np.ones(n),
                sliding_count=np.ones(n))


def test_observables_are_written_with_each_frame_checkpoint_and_every_few_seconds(
        tmp_path, monkeypatch):
    """A run gathers its observable rows in memory (one row at a time, h5py's bookkeeping
    took more time than the steps between samples) and writes them with the next frame, at a
    checkpoint (whose row counts must include them), once FLUSH_SECONDS have passed, and at
    the end: a reader never sees more than a few seconds' lag, a resume cuts at the right row."""
    path = tmp_path / "r.h5"
    w = io.RunWriter(path, "x = 1", 1, np.ones(8), np.ones(8))
    monkeypatch.setattr(io, "FLUSH_SECONDS", 1e9)

    def mu_rows():
        return w.f["observables/mu/value"][:].tolist() if "mu" in w.f["observables"] else []

    for k in range(3):
        w.append_observables(10 * k, 0.1 * k, {"mu": 0.3 + k, "hist": np.arange(4) + k})
    assert mu_rows() == []                               # gathered, not written yet
    w.append_frame(30, 0.3, Box(5.0, 5.0, 0.0), _frame_arrays(8))
    assert mu_rows() == [0.3, 1.3, 2.3]                  # with the frame
    assert w.f["observables/hist/value"][2].tolist() == [2, 3, 4, 5]
    assert w.f["observables/mu/step"][:].tolist() == [0, 10, 20]
    w.append_observables(40, 0.4, {"mu": 4.0, "hist": np.zeros(4, int)})
    assert w.rows()["observables/mu/value"] == 4          # a checkpoint's rows: written first
    monkeypatch.setattr(io, "FLUSH_SECONDS", 0.0)
    w.append_observables(50, 0.5, {"mu": 5.0, "hist": np.zeros(4, int)})
    assert mu_rows()[-1] == 5.0                          # the time has come: written
    monkeypatch.setattr(io, "FLUSH_SECONDS", 1e9)
    w.append_observables(60, 0.6, {"mu": 6.0, "hist": np.zeros(4, int)})
    w.close()                                            # the end: written
    with h5py.File(path, "r") as f:
        assert f["observables/mu/value"][:].tolist() == [0.3, 1.3, 2.3, 4.0, 5.0, 6.0]
        assert f["observables/mu/time"][-1] == 0.6


def test_disk_nearly_full_stops_writing_and_keeps_the_file_readable(tmp_path, monkeypatch):
    path = tmp_path / "r.h5"
    w = io.RunWriter(path, "x = 1", 1, np.ones(8), np.ones(8))
    for k in range(3):
        w.append_frame(k, 0.1 * k, Box(5.0, 5.0, 0.0), _frame_arrays(8))
    monkeypatch.setattr(io, "_free_bytes", lambda p: 5 * 2**20)   # 5 MB left < 32 MB kept
    with pytest.raises(io.RunFileError, match="only 5.0 MB left") as exc:
        w.append_frame(3, 0.3, Box(5.0, 5.0, 0.0), _frame_arrays(8))
    assert "\n" not in str(exc.value)
    w.close()
    assert io.frame_count(path) == 3                  # every frame before is there
    with pytest.raises(io.RunFileError, match="cannot start"):
        io.RunWriter(tmp_path / "new.h5", "x = 1", 1, np.ones(8), np.ones(8))


@pytest.mark.slow
def test_one_system_that_blows_up_is_stopped_alone(tmp_path):
    base = {"system.particles": 40, "preparation.duration": 0.5, "flow.inertial_number": 0.1,
            "run.strain": 0.2, "run.transient_strain": 0.05, "run.observable_interval": 0.01}
    good = load(overrides=base)
    # a barostat a million times too soft (K = 1e-5 P) makes the box run away
    bad = load(overrides={**base, "barostat.modulus": 1e-5})
    outs = [str(tmp_path / "good.h5"), str(tmp_path / "bad.h5")]
    sim = Simulation([good, bad])
    summaries = sim.run(outputs=outs)
    assert summaries[0] is not None and summaries[1] is None
    why = sim.failures[1]
    assert why.startswith("system 1 (I = 0.1, A = 0) failed at step") and "\n" not in why
    assert any(w in why for w in ("overlap", "non-finite", "runaway", "overflow")), why
    with h5py.File(outs[1], "r") as f:
        assert io.as_str(f.attrs["status"]) == "failed" and io.as_str(f.attrs["failure"]) == why
    alone = Simulation(good).run()[0]
    assert alone["mu"] == summaries[0]["mu"]          # the good one never noticed
    alone_file = tmp_path / "alone.h5"
    with pytest.raises(SimulationError, match="system 0 .* failed at step"):
        Simulation(bad).run(outputs=[str(alone_file)], checkpoint=str(alone_file) + ".ckpt")
    line = describe(alone_file)          # what `activegran info` prints
    assert "failed (system 0" in line and "last good checkpoint at" in line, line
    assert Simulation.from_checkpoint(str(alone_file) + ".ckpt").started is False  # before it


@pytest.fixture
def tiny_disk(tmp_path):
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=5m", "tmpfs", str(mnt)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tiny tmpfs here ({r.stderr.strip()}); the injected "
                    f"disk-full test above still runs")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.mark.slow
def test_sweep_on_a_full_disk_reports_points_keeps_finished_and_rerun_finishes(
        tiny_disk, tmp_path, monkeypatch):
    monkeypatch.setenv("ACTIVEGRAN_DISK_RESERVE_MB", "1")
    text = TINY.replace("batch = 2", "batch = 1")      # one point per worker: one file each
    s = sweep.load(write_sweep(tmp_path / "def", text))
    d = tiny_disk / "run"
    messages = []
    opts = sweep.resolve_options(s.options, workers=1)
    first = sweep.run(s, d, options=opts, progress=False, log=messages.append)
    assert not first.ok and first.failed, "the 5 MB disk should have filled"
    for pid, why in first.failed.items():
        assert "left on its disk" in why or "disk full" in why, why
        assert any(m.startswith(f"FAILED {pid}") for m in messages)
    done = {pid: (d / "points" / f"{pid}.h5").stat().st_mtime_ns for pid in first.completed}
    assert set(rows_by_id(d)) == set(first.completed)
    subprocess.run(["mount", "-o", "remount,size=64m", str(tiny_disk)], check=True)
    second = sweep.run(s, d, options=opts, progress=False, log=messages.append)
    assert second.ok and second.already_done == len(first.completed)
    assert sorted(second.completed) == sorted(first.failed)
    assert set(rows_by_id(d)) == {p.id for p in s.points}
    for pid, mtime in done.items():                    # finished points were not redone
        assert (d / "points" / f"{pid}.h5").stat().st_mtime_ns == mtime
    assert not [p for p in Path(d / "points").iterdir()
                if p.suffix in (".part", ".ckpt", ".tmp", ".new")]
