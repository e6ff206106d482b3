"""Where sweep groups run: worker processes on this machine, or a Slurm job array.

An executor takes a picklable function and a list of argument tuples (one per
task: here, one group of sweep points advanced as one batched Simulation) and
yields ``(task_index, result, error)`` as tasks finish, in any order; ``error``
is a one-line string (and ``result`` None) when the task raised or its worker
died.  :meth:`close` stops what has not started yet.

- :class:`LocalExecutor`: a fresh *spawn*-ed process per task (Taichi state does
  not survive ``fork``; every task initialises Taichi itself), with a pipe back;
  a killed worker fails only its own task.  A worker ends with the process that
  started it, whatever kills that one: on Linux the kernel sends it SIGTERM when
  its parent dies (``prctl(PR_SET_PDEATHSIG)``), and everywhere a watchdog thread
  sees the parent pid change (SIGTERM then); SIGTERM lets a running Simulation
  checkpoint at its next sample step, and ``ORPHAN_GRACE_S`` later the worker
  exits regardless.
- :class:`SlurmExecutor`: a submitit job array (``map_array``); submitit is the
  optional extra ``activegran[slurm]`` and is imported only here, lazily.

No Taichi here.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing import connection as mp_connection
from pathlib import Path

from ..errors import one_line


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


ORPHAN_GRACE_S = 5.0   # a worker whose parent died exits at most this long after SIGTERM
ORPHAN_EXIT = 75       # its exit status then
_WATCH_S = 0.5         # how often the watchdog looks at the parent pid
PR_SET_PDEATHSIG = 1   # <linux/prctl.h>


def _parent_death_signal() -> bool:
    """Linux: have the kernel send this process SIGTERM when its parent dies; False elsewhere.

    (The "parent" is the thread that started this process: the executor's, which
    lives until its workers are done.)
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
    except (OSError, AttributeError):  # pragma: no cover - a libc without prctl
        return False


def _watch_parent(parent_pid: int):
    """End this worker when the process ``parent_pid`` is no longer its parent.

    The kernel's parent-death signal (Linux) or, failing that, the watchdog sends
    SIGTERM (a running Simulation checkpoints and stops); the watchdog makes the
    process exit ``ORPHAN_GRACE_S`` later if it is still there.
    """
    signalled = _parent_death_signal()
    if os.getppid() != parent_pid:   # the parent died before the signal was armed
        os._exit(ORPHAN_EXIT)

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(_WATCH_S)
        if not signalled:
            os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(ORPHAN_GRACE_S)
        os._exit(ORPHAN_EXIT)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _child(conn, fn, args, parent_pid=None):
    """In the worker: run the task, send ("ok", result) or ("error", one line) back.

    ``parent_pid``: the executor's process; the worker ends when that one does.
    """
    if parent_pid is not None:
        _watch_parent(parent_pid)
    try:
        message = ("ok", fn(*args))
    except BaseException as exc:  # noqa: BLE001 - everything goes back as one line
        message = ("error", one_line(exc))
    try:
        conn.send(message)
    except OSError:
        if parent_pid is None or os.getppid() == parent_pid:
            raise
        # nobody to report to: the parent is gone (its files say where the task got to)
    finally:
        conn.close()


def _death(proc) -> str:
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"its worker process was killed by {name} (killed, out of memory or crashed)"
    return f"its worker process exited with code {code} before reporting (crashed?)"


class LocalExecutor:
    """At most ``workers`` processes on this machine, a fresh one per task.

    Each task runs in its own *spawn*-ed process with a pipe back: a worker that is
    killed or crashes fails its own task only (reported with the signal), the
    other tasks go on.  The workers end when this process does (module docstring).
    """

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = max(1, int(workers or cpu_count()))
        self._running: dict = {}

    def run(self, fn, tasks):
        ctx = multiprocessing.get_context("spawn")
        queue = list(enumerate(tasks))[::-1]
        running = self._running
        try:
            while queue or running:
                while queue and len(running) < self.workers:
                    k, args = queue.pop()
                    recv, send = ctx.Pipe(duplex=False)
                    proc = ctx.Process(target=_child, args=(send, fn, args, os.getpid()),
                                       name=f"task-{k}")
                    proc.start()
                    send.close()
                    running[k] = (proc, recv)
                waitables = [w for proc, recv in running.values() for w in (recv, proc.sentinel)]
                ready = set(mp_connection.wait(waitables))
                for k, (proc, recv) in list(running.items()):
                    if recv not in ready and proc.sentinel not in ready:
                        continue
                    message = None
                    try:
                        if recv.poll():
                            message = recv.recv()
                    except (EOFError, OSError):
                        message = None
                    if message is None and proc.is_alive():
                        continue   # the pipe woke us but the result is not complete yet
                    proc.join()
                    recv.close()
                    del running[k]
                    if message is None:
                        yield k, None, _death(proc)
                    elif message[0] == "ok":
                        yield k, message[1], None
                    else:
                        yield k, None, message[1]
        finally:
            self.close()

    def close(self):
        """End the running workers (SIGTERM: they stop at their next sample step)."""
        running, self._running = dict(self._running), {}
        for proc, _ in running.values():
            if proc.is_alive():
                proc.terminate()
        for proc, recv in running.values():
            proc.join(timeout=30)
            if proc.is_alive():
                proc.kill()
                proc.join()
            recv.close()


@dataclass(frozen=True)
class SlurmOptions:
    """sbatch resources of every array task (``[sweep.slurm]`` in a sweep file)."""

    partition: str = ""            # "" = the cluster's default partition
    time_min: int = 60             # wall-clock limit of one task [minutes]
    cpus_per_task: int = 1         # also the Taichi CPU threads of the task
    array_parallelism: int = 256   # most array tasks running at once
    mem_gb: float = 0.0            # 0 = the cluster's default
    gpus_per_node: int = 0         # > 0 with engine.arch = "cuda"
    account: str = ""
    qos: str = ""
    setup: tuple = ()              # extra shell lines before the task (module load ...)
    poll_s: float = 1.0            # how often to look for finished tasks [s]
    lost_after_s: float = 60.0     # a task gone from squeue without a result for this long fails


def _submitit():
    try:
        import submitit
    except ImportError:
        raise ValueError("the slurm executor needs submitit: pip install 'activegran[slurm]' "
                         "(submitit==1.5.4)") from None
    return submitit


class SlurmExecutor:
    """One Slurm job array (submitit ``map_array``) with logs in ``folder``."""

    name = "slurm"

    def __init__(self, folder, options: SlurmOptions | None = None, job_name: str = "activegran"):
        self.folder = Path(folder)
        self.options = options or SlurmOptions()
        self.job_name = job_name
        self._jobs = []

    def _executor(self):
        submitit = _submitit()
        if shutil.which("sbatch") is None:
            raise ValueError("the slurm executor needs sbatch on PATH (a Slurm login node; "
                             "scripts/slurm_local.sh start runs a one-node Slurm here)")
        self.folder.mkdir(parents=True, exist_ok=True)
        o = self.options
        # the tasks import activegran: make this checkout importable even when not installed
        root = Path(__file__).resolve().parents[2]   # activegran/sweep/executors.py -> the checkout
        setup = [f'export PYTHONPATH="{root}${{PYTHONPATH:+:$PYTHONPATH}}"', *o.setup]
        params = dict(timeout_min=int(o.time_min), cpus_per_task=int(o.cpus_per_task),
                      name=self.job_name, slurm_array_parallelism=int(o.array_parallelism),
                      slurm_setup=setup)
        if o.partition:
            params["slurm_partition"] = o.partition
        if o.mem_gb:
            params["mem_gb"] = float(o.mem_gb)
        if o.gpus_per_node:
            params["gpus_per_node"] = int(o.gpus_per_node)
        if o.account:
            params["slurm_account"] = o.account
        if o.qos:
            params["slurm_qos"] = o.qos
        ex = submitit.AutoExecutor(folder=self.folder, cluster="slurm")
        ex.update_parameters(**params)
        return ex

    def _queued(self) -> set[str] | None:
        """Job ids Slurm still knows as pending or running (one per array task), None if unknown."""
        try:
            out = subprocess.run(["squeue", "-h", "-r", "-o", "%i"], capture_output=True,
                                 text=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            return None
        if out.returncode != 0:
            return None
        return {ln.strip() for ln in out.stdout.splitlines() if ln.strip()}

    def run(self, fn, tasks):
        if not tasks:
            return
        # without accounting (slurmdbd) submitit warns on every sacct call: the results
        # still come back through the folder, which is all this executor reads
        logging.getLogger("submitit").setLevel(logging.ERROR)
        ex = self._executor()
        columns = list(zip(*tasks))
        try:
            jobs = ex.map_array(fn, *columns)
        except Exception as exc:
            raise ValueError(f"sbatch refused the sweep's job array: {one_line(exc)}") from None
        self._jobs = jobs
        pending = dict(enumerate(jobs))
        gone_since: dict[int, float] = {}
        last_queue = 0.0
        try:
            while pending:
                progressed = False
                for k, job in list(pending.items()):
                    if job.paths.result_pickle.exists():
                        del pending[k]
                        progressed = True
                        try:
                            yield k, job.result(), None
                        except Exception as exc:
                            # submitit's message is the task's traceback: keep its last line
                            yield k, None, f"slurm job {job.job_id}: {one_line(str(exc), last=True)}"
                now = time.monotonic()
                if pending and now - last_queue > max(5.0, 5 * self.options.poll_s):
                    last_queue = now
                    queued = self._queued()
                    for k, job in list(pending.items()):
                        if queued is None or str(job.job_id) in queued:
                            gone_since.pop(k, None)
                            continue
                        first = gone_since.setdefault(k, now)
                        if now - first > self.options.lost_after_s:
                            del pending[k]
                            log = self.folder / f"{job.job_id}_0_log.err"
                            yield k, None, (f"slurm job {job.job_id} ended without a result "
                                            f"(time limit, cancelled or node failure?); see {log}")
                if pending and not progressed:
                    time.sleep(self.options.poll_s)
        finally:
            self.close()

    def close(self):
        """Cancel the array tasks that have not finished (on interrupt or error)."""
        for job in self._jobs:
            try:
                if not job.paths.result_pickle.exists():
                    job.cancel(check=False)
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass
        self._jobs = []
