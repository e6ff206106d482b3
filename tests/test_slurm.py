"""The slurm executor on a real one-node Slurm (issue 4): same index as the local executor.

``scripts/slurm_local.sh start`` installs (apt-get) and starts munged, slurmctld and
slurmd on this machine; the fixture stops them again at the end (unless they were
already running before the test, which it then leaves alone).  Needs root, as CI has.
"""

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from activegran import sweep

from .test_sweep import read_index, rows_by_id, write_sweep

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "slurm_local.sh"


def _script(action: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SCRIPT), action], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def slurm_cluster():
    if shutil.which("apt-get") is None and shutil.which("slurmctld") is None:
        pytest.skip("Slurm is not installed and there is no apt-get to install "
                    "slurmctld slurmd slurm-client munge")
    status = _script("status", timeout=60).stdout
    already = "slurmctld running" in status and "slurmd running" in status
    t0 = time.perf_counter()
    started = _script("start")
    assert started.returncode == 0, f"slurm_local.sh start failed: {started.stderr.strip()}"
    info = subprocess.run(["sinfo", "-h", "-o", "%t"], capture_output=True, text=True)
    assert info.stdout.split()[0] in ("idle", "mix", "alloc"), info.stdout
    yield dict(start_s=time.perf_counter() - t0)
    if not already:
        stopped = _script("stop", timeout=120)
        assert stopped.returncode == 0, stopped.stderr


def test_slurm_executor_gives_the_local_index(slurm_cluster, tmp_path):
    s = sweep.load(write_sweep(tmp_path))
    local = sweep.run(s, tmp_path / "local", progress=False, log=lambda msg: None)
    assert local.ok
    opts = sweep.resolve_options(s.options, executor="slurm", cpus_per_task=1, time_min=10,
                                 array_parallelism=4, poll_s=0.5)
    t0 = time.perf_counter()
    messages, locks = [], []

    def log(msg):   # while the array runs, the directory lock is this (submitting) process's
        messages.append(msg)
        locks.append((tmp_path / "slurm" / ".sweep.lock").read_text())

    on_slurm = sweep.run(s, tmp_path / "slurm", options=opts, progress=False, log=log)
    seconds = time.perf_counter() - t0
    assert on_slurm.ok and not on_slurm.failed, messages
    assert locks and all(text.startswith(f"pid={os.getpid()} host=") for text in locks), locks
    assert (tmp_path / "slurm" / ".sweep.lock").read_text() == ""
    # each array task let its group lock go (no group-*.lock left behind)
    assert not list((tmp_path / "slurm" / "points").glob("group-*.lock"))
    assert len(on_slurm.completed) == 4
    # every group went through sbatch: submitit's pickles and logs are in DIR/slurm
    logs = list((tmp_path / "slurm" / "slurm").glob("*_log.out"))
    assert logs, "no submitit logs in DIR/slurm"
    ours, theirs = rows_by_id(tmp_path / "slurm"), rows_by_id(tmp_path / "local")
    assert set(ours) == set(theirs)
    for pid in ours:  # same seeds, same summary numbers (the engine is deterministic)
        assert ours[pid] == theirs[pid]
    assert [r["seed"] for r in read_index(tmp_path / "slurm")] == ["1"] * 4
    assert seconds < 300
    # nothing left to do: a second run submits no job
    again = sweep.run(s, tmp_path / "slurm", options=opts, progress=False, log=messages.append)
    assert again.ok and again.completed == []
