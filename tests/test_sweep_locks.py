"""A killed sweep takes its workers with it: each parent-death mechanism alone."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINUX_PROC = Path("/proc/self/stat").exists()
GONE_WITHIN_S = 15.0   # generous: the workers end within about a second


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
ORPHAN_SCRIPT = """
import os, signal, sys, time, types, multiprocessing
from activegran import executors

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


