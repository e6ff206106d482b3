"""Runs killed for real (SIGKILL / SIGTERM at random moments) lose nothing."""

import os
import random
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from activegran import io
from activegran.cli import main
from activegran.config import load
from activegran.io import frame_count, read_frame
from activegran.simulation import Simulation

from .test_checkpoint import assert_same_files

SETTINGS = {
    "system.particles": 60, "preparation.duration": 1.0, "flow.inertial_number": 0.1,
    "flow.activity": 0.3, "run.strain": 2.5, "run.transient_strain": 0.2,
    "run.observable_interval": 0.02, "run.frame_interval": 0.1, "run.error_blocks": 4,
}
ARGS = [a for k, v in SETTINGS.items() for a in ("--set", f"{k}={v}")]


def start(*args):
    env = dict(os.environ, TI_LOG_LEVEL="error")
    return subprocess.Popen([sys.executable, "-m", "activegran.cli", "run", "-q", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def kill_after_checkpoint(proc, ckpt, rng, sig=signal.SIGKILL, before=None):
    """Wait for a (new) checkpoint, then a random moment, then the signal."""
    t0 = time.time()
    while time.time() - t0 < 300:
        if proc.poll() is not None:
            return False
        if ckpt.exists() and (before is None or ckpt.stat().st_mtime_ns != before):
            break
        time.sleep(0.05)
    time.sleep(rng.uniform(0.0, 0.8))
    if proc.poll() is not None:
        return False
    proc.send_signal(sig)
    proc.wait()
    return True


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    path = tmp_path_factory.mktemp("ref") / "ref.h5"
    Simulation(load(overrides=SETTINGS)).run(outputs=[str(path)])
    return path


def info(path, capsys) -> str:
    assert main(["info", str(path)]) == 0
    return capsys.readouterr().out.strip()


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_is_bit_identical(reference, tmp_path, capsys):
    rng = random.Random(int(os.environ.get("ACTIVEGRAN_TEST_SEED", "0")) or None)
    out = tmp_path / "run.h5"
    ckpt = tmp_path / "run.h5.ckpt"
    proc = start(*ARGS, "-o", str(out), "--checkpoint-every", "0.3")
    kills = 0
    killed = kill_after_checkpoint(proc, ckpt, rng)
    while killed and kills < 2:      # killed fresh, then killed again after a resume
        kills += 1
        with h5py.File(out, "r") as f:                 # the killed file opens
            assert io.as_str(f.attrs["status"]) == "running"
        if frame_count(out):                            # (none yet while preparing)
            assert np.all(np.isfinite(read_frame(out, -1).position))
        assert "resumable" in info(out, capsys)
        before = ckpt.stat().st_mtime_ns
        proc = start("--resume", str(out), "--checkpoint-every", "0.3")
        killed = kill_after_checkpoint(proc, ckpt, rng, before=before)
    if not killed:
        assert proc.wait() == 0, proc.stderr.read()
    else:
        proc = start("--resume", str(out))
        assert proc.wait() == 0, proc.stderr.read()
    assert kills >= 1, "the run ended before it could be killed: make it longer"
    assert not ckpt.exists()
    assert info(out, capsys).split(";")[0].endswith("complete")
    assert_same_files(out, reference)


@pytest.mark.slow
def test_sigterm_checkpoints_and_says_how_to_resume(reference, tmp_path, capsys):
    out = tmp_path / "run.h5"
    ckpt = tmp_path / "run.h5.ckpt"
    proc = start(*ARGS, "-o", str(out), "--checkpoint-every", "1000")
    t0 = time.time()
    while not ckpt.exists() and time.time() - t0 < 300:   # written at the end of preparation
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait() == 128 + signal.SIGTERM
    err = proc.stderr.read().strip().splitlines()
    assert len(err) == 1 and "SIGTERM" in err[0] and f"--resume {out}" in err[0], err
    assert "resumable (interrupted)" in info(out, capsys)
    assert main(["run", "-q", "--resume", str(out)]) == 0
    assert_same_files(out, reference)
    assert main(["run", "--resume", str(out)]) == 2           # complete: nothing to resume
    assert "complete: nothing to resume" in capsys.readouterr().err


def test_sigkill_without_checkpoints_leaves_a_readable_truncated_file(tmp_path, capsys):
    out = tmp_path / "run.h5"
    proc = start(*ARGS, "-o", str(out), "--checkpoint-every", "-1")
    t0 = time.time()
    while time.time() - t0 < 300:
        if out.exists():
            try:
                with h5py.File(out, "r", locking=False) as f:
                    if "position" in f["particles/grains"] and \
                            f["particles/grains/position/value"].shape[0] >= 3:
                        break
            except (OSError, RuntimeError, KeyError):   # read while the run writes it
                pass
        time.sleep(0.1)
    proc.kill()
    proc.wait()
    line = info(out, capsys)
    assert "truncated" in line and "rerun" in line
    assert read_frame(out, -1).position.shape == (60, 2)
    assert main(["run", "--resume", str(out)]) == 2
    assert "cannot be resumed" in capsys.readouterr().err
