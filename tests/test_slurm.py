"""The slurm executor on a real one-node Slurm: the same index as the local executor.

Runs only when asked, with ``ACTIVEGRAN_TEST_SLURM=1`` and a Slurm already up (``sinfo``
answers, the node idle); it never installs or starts anything.  ``.ci/run`` brings up a
one-node Slurm with ``scripts/slurm_local.sh start`` (root, apt-get) and switches it on.
"""

import os
import shutil
import subprocess
import time

import pytest

from activegran import sweep

from .test_sweep import read_index, rows_by_id, write_sweep

ENV = "ACTIVEGRAN_TEST_SLURM"


@pytest.fixture(scope="module")
def slurm_cluster():
    if os.environ.get(ENV, "") != "1":
        pytest.skip(f"Slurm test not asked for: set {ENV}=1 with a Slurm running "
                    "(scripts/slurm_local.sh start)")
    if shutil.which("sinfo") is None:
        pytest.fail(f"{ENV}=1 but there is no sinfo: start a Slurm first "
                    "(scripts/slurm_local.sh start)")
    info = subprocess.run(["sinfo", "-h", "-o", "%t"], capture_output=True, text=True, timeout=60)
    states = info.stdout.split()
    assert states and states[0] in ("idle", "mix", "alloc"), (
        f"{ENV}=1 but Slurm's node is not up (sinfo: {info.stdout.strip() or info.stderr.strip()}): "
        "scripts/slurm_local.sh start")
    return states[0]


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
