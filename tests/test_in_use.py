"""A run file that another process is writing is named in use, never corrupt (exit code 3).

A live writer (a RunWriter held open in another process) makes HDF5's file lock fail for
every reader: ``info``, ``render``, ``export`` and ``analyze`` say "in use by another
process" with the writer's pid, and a sweep leaves such a point alone.  No Taichi here.
"""

import os
import pickle
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from activegran import analysis, io, sweep
from activegran.cli import main

pytestmark = pytest.mark.skipif(
    os.environ.get("HDF5_USE_FILE_LOCKING", "").upper() == "FALSE",
    reason="HDF5 file locking is off: an open file cannot be seen")

WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    from activegran import io
    if sys.argv[2:] == ["reopen"]:   # as a run resumed from its checkpoint
        w = io.RunWriter.reopen(sys.argv[1], {})
    else:
        w = io.RunWriter(sys.argv[1], "[flow]\\nactivity = 0.0\\n", 1, np.ones(4), np.ones(4))
    print("open", flush=True)
    sys.stdin.read()   # until the test lets go
    w.close()
""")

HOLDER = textwrap.dedent("""
    import sys
    import h5py
    f = h5py.File(sys.argv[1], "r+")
    print("open", flush=True)
    sys.stdin.read()
    f.close()
""")


class Holding:
    """A process that holds ``path`` open for writing until the ``with`` ends."""

    def __init__(self, script: str, path, *args: str):
        self.proc = subprocess.Popen([sys.executable, "-c", script, str(path), *args],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def __enter__(self):
        line = self.proc.stdout.readline().strip()
        if line != "open":
            self.proc.kill()
            raise AssertionError(f"the writer did not start: {line!r}")
        return self.proc

    def __exit__(self, *exc):
        self.proc.stdin.close()
        try:
            self.proc.wait(timeout=60)
        finally:
            self.proc.kill()


def said(capsys, argv) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    return rc, err


@pytest.mark.parametrize("how", ["new", "reopen"])
def test_info_render_export_analyze_name_a_file_a_live_run_writes(tmp_path, capsys, how):
    sweep_dir = tmp_path / "sweep"   # a sweep directory whose one point is being written
    path = sweep_dir / "points" / "run.h5"
    sweep_dir.mkdir()
    (sweep_dir / "index.csv").write_text("point_id,file\nI0.1_A0_x,points/run.h5\n")
    if how == "reopen":   # written by this process first: the resuming one is named
        io.RunWriter(path, "[flow]\nactivity = 0.0\n", 1, np.ones(4), np.ones(4)).close()
    with Holding(WRITER, path, how) as writer:
        expected = (f"activegran: {path} is in use by another process (an activegran run, pid "
                    f"{writer.pid} on {socket.gethostname()}): wait for it to finish")
        for argv in (["info", str(path)],
                     ["render", str(path), "--snapshot", str(tmp_path / "snap.png"), "-q"],
                     ["export", str(path), "-o", str(tmp_path / "run.gsd"), "-q"],
                     ["analyze", str(sweep_dir), "-o", str(tmp_path / "report")]):
            rc, err = said(capsys, argv)
            assert rc == 3, (argv, err)
            assert err.startswith(expected) and "\n" not in err, (argv, err)
            assert "corrupt" not in err and "truncated" not in err
        assert not (tmp_path / "snap.png").exists() and not (tmp_path / "report").exists()
    rc, err = said(capsys, ["info", str(path)])   # the writer is gone: readable again
    assert rc == 0 and "in use" not in err, err


def test_without_a_live_writer_named_the_file_is_in_use_without_a_pid(tmp_path, capsys):
    """Held by a process that is not the writer the file names (gone), or by one that names
    none: in use all the same, with no pid."""
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    files = []
    for name, attrs in (("gone.h5", {"writer_pid": gone.pid}), ("unnamed.h5", None)):
        path = tmp_path / name
        with io.RunWriter(path, "[flow]\nactivity = 0.0\n", 1, np.ones(4), np.ones(4)) as w:
            for key in ("writer_pid", "writer_host"):
                del w.f.attrs[key]
            w.f.attrs.update(attrs or {})
        files.append(path)
    for path in files:
        with Holding(HOLDER, path):
            rc, err = said(capsys, ["info", str(path)])
            assert rc == 3 and err == (f"activegran: {path} is in use by another process: wait "
                                       "for it to finish (or stop it), then try again"), err
            with pytest.raises(io.RunFileInUse) as exc:
                io.open_run(path)
            assert exc.value.pid is None
            again = pickle.loads(pickle.dumps(exc.value))   # a worker's error crosses processes
            assert str(again) == str(exc.value) and isinstance(again, io.RunFileError)


def test_a_sweep_leaves_a_finished_point_in_use_alone(tmp_path):
    """A finished point's file that another process has open: reported in use, not moved
    aside as damaged and redone."""
    s = sweep.from_dict({"base": {"system.particles": 32},
                         "points": [{"flow.inertial_number": 0.2, "flow.activity": 0.0}]})
    p = s.points[0]
    final = tmp_path / "points" / p.file_name
    with io.RunWriter(final, p.toml, 1, np.ones(32), np.ones(32)) as w:
        summary = {k: 0.25 for k in analysis.REQUIRED_COLUMNS}
        summary.update(inertial_number=0.2, activity=0.0, dz_hist=np.arange(24))
        w.write_summary(summary)
    messages = []
    with Holding(HOLDER, final):
        report = sweep.run(s, tmp_path, progress=False, log=messages.append)
        assert not report.ok and not report.set_aside and not report.completed
        assert list(report.in_use) == [p.id] and "in use by another process" in report.in_use[p.id]
        assert any(m.startswith(f"IN USE {p.id}") for m in messages), messages
        assert sorted(f.name for f in final.parent.iterdir()) == [p.file_name]
    report = sweep.run(s, tmp_path, progress=False, log=messages.append)   # let go: done
    assert report.ok and report.already_done == 1
