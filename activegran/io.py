"""One HDF5 file per run in H5MD layout (h5py); readers return plain numpy.

Layout (``SCHEMA_VERSION`` in ``/h5md@activegran_schema``)::

    /h5md                     H5MD 1.1 metadata (author, creator)
    /particles/grains/box     dimension=2, boundary=periodic; edges: time-dependent
                              (T, 2, 2) rows [[L_x, 0], [offset, L_y]] (Lees-Edwards)
    /particles/grains/{position, velocity}/value   (T, N, 2)
    /particles/grains/{theta, omega, delta_z, contact_count, sliding_count}/value (T, N)
    /particles/grains/{diameter, mass}             (N,) fixed
    /observables/<name>/{value, step, time}        (T,) series; kymograph: (T, W)
    /parameters               config (TOML text), version, git_commit, seed;
                              @model_version (config.MODEL_VERSION; absent: 1)
    /summary/<key>            one scalar per steady-state result (+ <key>_err)

Every time-dependent dataset is chunked and resizable.  The file is flushed after each
frame, so a reader sees every frame written before a crash; observables (a row of ~30
series each sample) are gathered in memory and written together with each frame, at each
checkpoint, at the end, and at least every ``FLUSH_SECONDS`` (one row at a time, the
bookkeeping of h5py took more time than the steps between samples).
The read-only :class:`~activegran.runfile.RunFile` wrapper (one-line errors) lives in
:mod:`activegran.runfile`; its names are importable from here too. No Taichi here.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import socket
import subprocess
import sys
import time as _time
from pathlib import Path

import numpy as np

from . import __version__
from . import config as _config
from .frame import Box, Frame
from .runfile import RunFile, RunFileError, RunFileInUse, _detail, _h5py, as_str, text

SCHEMA_VERSION = 2
# Schema 1 (before the axial e-x statistics): its summary has angle_fx / amp_fx / angle_fv /
# amp_fv (first harmonics, radians) instead of axis_ex / angle_ev (docs/model.md); it is
# read with a one-line note.
OLD_SCHEMAS = {1: "written before the axial orientation statistics: its summary has the old "
                  "angle_fx/angle_fv (first harmonic, radians) and no axis_ex/angle_ev; rerun "
                  "the point to get them"}
DISK_RESERVE_MB = int(os.environ.get("ACTIVEGRAN_DISK_RESERVE_MB", "32"))
# the longest a run keeps observables in memory before writing them (RunWriter)
FLUSH_SECONDS = 5.0


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _series(group, name, shape_tail, dtype):
    g = group.require_group(name)
    if "value" not in g:
        chunk_rows = max(1, min(1024, (1 << 18) // max(1, int(np.prod(shape_tail or (1,))))))
        g.create_dataset("value", shape=(0, *shape_tail), maxshape=(None, *shape_tail),
                         dtype=dtype, chunks=(chunk_rows, *shape_tail))
        g.create_dataset("step", shape=(0,), maxshape=(None,), dtype="i8", chunks=(1024,))
        g.create_dataset("time", shape=(0,), maxshape=(None,), dtype="f8", chunks=(1024,))
    return g


def _free_bytes(path: Path) -> int:
    try:
        return shutil.disk_usage(path.parent).free
    except OSError:
        return 1 << 62   # unknown: let the write itself tell


def _check_free(path: Path, doing: str, after: str):
    """Refuse to write while fewer than ``DISK_RESERVE_MB`` are free on ``path``'s disk."""
    free = _free_bytes(path)
    if free < DISK_RESERVE_MB * 2**20:
        raise RunFileError(
            f"cannot {doing} {path}: only {free / 2**20:.1f} MB left on its disk (activegran "
            f"keeps {DISK_RESERVE_MB} MB free, ACTIVEGRAN_DISK_RESERVE_MB): {after}")


def _series_datasets(f) -> dict:
    """{"observables/mu/value": dataset, ...}: every resizable (time-series) dataset."""
    out = {}

    def visit(name, obj):
        if hasattr(obj, "maxshape") and obj.maxshape and obj.maxshape[0] is None:
            out[name] = obj

    f.visititems(visit)
    return out


def _append(g, values, steps, times):
    """Rows ``values[k]`` at ``steps[k]``, ``times[k]`` onto the series of group g."""
    n, k = g["value"].shape[0], len(steps)
    for key, v in (("value", values), ("step", steps), ("time", times)):
        ds = g[key]
        ds.resize(n + k, axis=0)
        ds[n:n + k] = v


def _skeleton(f, config_toml, seed, diameter, mass, attrs):
    """H5MD metadata, fixed per-grain data and parameters of a new run file."""
    h = f.create_group("h5md")
    h.attrs["version"] = np.array([1, 1])
    h.attrs["activegran_schema"] = SCHEMA_VERSION
    h.create_group("author").attrs["name"] = text("activegran user")
    c = h.create_group("creator")
    c.attrs["name"] = text("activegran")
    c.attrs["version"] = text(__version__)
    grains = f.create_group("particles/grains")
    box = grains.create_group("box")
    box.attrs["dimension"] = 2
    box.attrs["boundary"] = np.array([b"periodic", b"periodic"])
    box.attrs["lees_edwards"] = text("image above shifted by edges[1,0] along x")
    grains.create_dataset("diameter", data=np.asarray(diameter, dtype="f8"))
    grains.create_dataset("mass", data=np.asarray(mass, dtype="f8"))
    p = f.create_group("parameters")
    p.create_dataset("config", data=text(config_toml))
    p.create_dataset("version", data=text(__version__))
    p.create_dataset("git_commit", data=text(git_commit()))
    p.create_dataset("seed", data=int(seed))
    p.attrs["model_version"] = _config.MODEL_VERSION   # the physics its config names
    for k, v in (attrs or {}).items():
        p.attrs[k] = text(v) if isinstance(v, str) else v
    f.create_group("observables")
    f.attrs["status"] = text("running")
    _name_writer(f)


def _name_writer(f):
    """Who has the file open for writing (``/@writer_pid``, ``/@writer_host``): named when a
    reader finds it locked (:class:`RunFileInUse`)."""
    f.attrs["writer_pid"] = os.getpid()
    f.attrs["writer_host"] = text(socket.gethostname())


class RunWriter:
    """Writes one system's run file.  Use as a context manager or call :meth:`close`."""

    def __init__(self, path, config_toml: str, seed: int, diameter, mass, attrs: dict | None = None):
        h5py = _h5py()
        self.path = Path(path)
        # the skeleton is written under a temporary name and renamed once flushed: a kill
        # at any moment leaves at ``path`` either nothing or a file that opens
        tmp = self.path.with_name(self.path.name + ".new")
        self.f = None
        self.n = len(diameter)
        self._pending, self._written = {}, _time.monotonic()   # observables not yet written
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            _check_free(self.path, "start", "make room and rerun")
            with h5py.File(tmp, "w") as f:
                _skeleton(f, config_toml, seed, diameter, mass, attrs)
            os.replace(tmp, self.path)
            self.f = h5py.File(self.path, "r+")
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise RunFileError(f"cannot write {self.path}: {exc}") from None

    @classmethod
    def reopen(cls, path, rows: dict):
        """Continue a run file from a checkpoint: every series is cut back to its length
        ``rows[name]`` at the checkpoint (series begun later are emptied), so a resumed run
        appends exactly what the uninterrupted one would have written."""
        h5py = _h5py()
        self = cls.__new__(cls)
        self.path = Path(path)
        self._pending, self._written = {}, _time.monotonic()
        try:
            self.f = h5py.File(self.path, "r+")
        except OSError as exc:
            raise RunFileError(f"cannot reopen {self.path} to resume it: {exc}") from None
        f = self.f
        for name, ds in _series_datasets(f).items():
            n = int(rows.get(name, 0))
            if ds.shape[0] < n:
                f.close()
                raise RunFileError(
                    f"{self.path}: {name} has {ds.shape[0]} rows, fewer than the {n} at the "
                    f"checkpoint (the file lost data): cannot resume it; rerun from the start")
            ds.resize(n, axis=0)
        if "summary" in f:
            del f["summary"]
        f.attrs["status"] = text("running")
        _name_writer(f)
        if "failure" in f.attrs:
            del f.attrs["failure"]
        self.n = int(f["particles/grains/diameter"].shape[0])
        f.flush()
        return self

    def set_parameters(self, **values):
        """Add attributes to the file's ``parameters`` group (results of the preparation)."""
        with self._writing():
            self.f["parameters"].attrs.update(values)

    def rows(self) -> dict:
        """Length of every time series now, the observables gathered written first (stored
        in checkpoints)."""
        self.flush()
        return {name: int(ds.shape[0]) for name, ds in _series_datasets(self.f).items()}

    @contextlib.contextmanager
    def _writing(self):
        """Every write: first the free-space guard (HDF5 files that hit a full disk are
        left unreadable, so we stop while ``DISK_RESERVE_MB`` are still free), then h5py's
        write errors (disk full, quota, I/O) as one-line RunFileErrors."""
        if self.f is None:
            raise RunFileError(f"cannot write {self.path}: it is closed after a write error")
        _check_free(self.path, "write", "make room and rerun; every frame written before is kept")
        try:
            yield
        except (OSError, RuntimeError) as exc:
            self._broken = True
            text = str(exc)
            reason = re.search(r"error message = '([^']*)'", text)
            why = reason.group(1) if reason else (text.splitlines()[0] if text else "I/O error")
            raise RunFileError(f"cannot write {self.path}: {why} (disk full?); the frames "
                               f"flushed before may be lost with it") from None

    def append_frame(self, step, time, box: Box, arrays: dict):
        with self._writing():
            self._append_frame(step, time, box, arrays)

    def _append_frame(self, step, time, box: Box, arrays: dict):
        grains = self.f["particles/grains"]
        self._write_observables()
        _append(_series(grains["box"], "edges", (2, 2), "f8"), [box.edges()], [step], [time])
        shapes = {"position": ((self.n, 2), "f8"), "velocity": ((self.n, 2), "f8"),
                  "theta": ((self.n,), "f8"), "omega": ((self.n,), "f8"),
                  "delta_z": ((self.n,), "f4"), "contact_count": ((self.n,), "i2"),
                  "sliding_count": ((self.n,), "i2")}
        for name, (shape, dtype) in shapes.items():
            _append(_series(grains, name, shape, dtype), [arrays[name]], [step], [time])
        self.f.flush()

    def append_observables(self, step, time, values: dict):
        """A row of observables (``{name: value}``), written with the next frame, checkpoint
        (:meth:`rows`), summary or status, or once ``FLUSH_SECONDS`` have passed."""
        for name, v in values.items():
            self._pending.setdefault(name, []).append((np.asarray(v), step, time))
        if _time.monotonic() - self._written > FLUSH_SECONDS:
            self.flush()

    def flush(self):
        """Write the observables gathered so far, and flush the file."""
        with self._writing():
            self._write_observables()
            self.f.flush()

    def _write_observables(self):
        obs = self.f["observables"]
        for name, rows in self._pending.items():
            v = rows[0][0]
            _append(_series(obs, name, v.shape, v.dtype if v.dtype.kind in "iu" else "f8"),
                    np.stack([r[0] for r in rows]), [r[1] for r in rows], [r[2] for r in rows])
        self._pending = {}
        self._written = _time.monotonic()

    def write_summary(self, summary: dict, status: str = "complete"):
        with self._writing():
            self._write_summary(summary, status)

    def _write_summary(self, summary: dict, status: str):
        self._write_observables()
        g = self.f.require_group("summary")
        for k, v in summary.items():
            if k in g:
                del g[k]
            g.create_dataset(k, data=text(v) if isinstance(v, str) else v)
        self.f.attrs["status"] = text(status)
        self.f.flush()

    def set_status(self, status: str, failure: str | None = None):
        """``running``, ``interrupted`` (checkpoint written, resumable), ``complete`` or
        ``failed`` (with the one-line ``failure`` message)."""
        with self._writing():
            self._write_observables()
            self.f.attrs["status"] = text(status)
            if failure is not None:
                self.f.attrs["failure"] = text(failure)
            self.f.flush()

    def close(self):
        """Write what is gathered (unless a write failed before) and close the file."""
        try:
            if self.f is not None and self._pending and not getattr(self, "_broken", False):
                self.flush()
        finally:
            self._close()

    def _close(self):
        f, self.f = self.f, None
        if f:
            try:
                f.close()
            except (OSError, RuntimeError):
                if not getattr(self, "_broken", False):
                    raise

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ------------------------------------------------------------------------- readers
# what every run file holds from its creation on (RunWriter.__init__)
REQUIRED_MEMBERS = ("particles/grains/diameter", "parameters/config", "observables")


def open_run(path) -> RunFile:
    """Open a run file read-only, with one-line errors for missing/corrupt/foreign files.

    Checks the schema version and the members every run file has; what is read later
    through the returned :class:`RunFile` raises :class:`RunFileError` when damaged.
    """
    h5py = _h5py()
    p = Path(path)
    if not p.exists():
        raise RunFileError(f"{p} does not exist")
    if p.is_dir():
        raise RunFileError(f"{p} is a directory, not a run file: give a .h5 file written by activegran")
    try:
        raw = h5py.File(p, "r")
    except OSError as exc:
        if _locked(exc):
            raise _in_use(p) from None
        raise RunFileError(
            f"{p} is not a readable HDF5 file (truncated or corrupt?): {_detail(exc)}") from None
    f = RunFile(raw, p)
    try:
        _check_run_file(f, p)
    except BaseException:
        raw.close()
        raise
    return f


def _locked(exc: OSError) -> bool:
    """HDF5 could not lock the file: another process has it open for writing (errno 11)."""
    return (isinstance(exc, BlockingIOError) or exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK)
            or "unable to lock file" in str(exc).lower())


def _in_use(p: Path) -> RunFileInUse:
    """The error for a run file another process writes, naming the writer that the file
    names (read without locking, attributes only) when it is still alive."""
    h5py = _h5py()
    try:
        with h5py.File(p, "r", locking=False) as f:
            pid, host = int(f.attrs["writer_pid"]), as_str(f.attrs.get("writer_host", ""))
    except Exception:  # noqa: BLE001 - mid-write, an older file without the attributes
        return RunFileInUse(p)
    if host in ("", socket.gethostname()):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:   # gone: some other process holds the file
            return RunFileInUse(p)
        except OSError:              # alive, another user's
            pass
    return RunFileInUse(p, pid, str(host) or None)


def _check_run_file(f: RunFile, p: Path):
    schema = f["h5md"].attrs.get("activegran_schema") if "h5md" in f else None
    if schema is None:
        raise RunFileError(f"{p} is not an activegran run file (no /h5md activegran schema)")
    schema = np.asarray(schema)
    if schema.shape != () or schema.dtype.kind not in "iu":
        raise RunFileError(f"{p} has an activegran schema version that is not an integer: not an "
                           "activegran run file, or a damaged one")
    schema = int(schema)
    if schema != SCHEMA_VERSION and schema not in OLD_SCHEMAS:
        raise RunFileError(
            f"{p} has schema version {schema}; this activegran reads version {SCHEMA_VERSION}: "
            "read it with the activegran that wrote it"
        )
    missing = [m for m in REQUIRED_MEMBERS if m not in f]
    if missing:
        raise RunFileError(f"{p} is damaged or incomplete: it has no /{', /'.join(missing)}")
    if schema in OLD_SCHEMAS:   # readable: said once, after every reason to refuse it
        note(f"{p} has schema version {schema}, {OLD_SCHEMAS[schema]}")


def note(message: str):
    """A one-line note on standard error, once per message in a process."""
    if message not in _NOTED:
        _NOTED.add(message)
        print(f"activegran: note: {message}", file=sys.stderr)


_NOTED: set = set()


def read_summary(path) -> dict:
    with open_run(path) as f:
        if "summary" not in f:
            raise RunFileError(f"{path} has no summary (run unfinished or failed)")
        return {k: as_str(f["summary"][k][()]) for k in f["summary"]}


def steady_start(path) -> float:
    """The strain a finished run's summary averages from (its ``run.transient_strain``): the
    last sample's strain less the summary's ``strain_averaged``."""
    last = float(read_observables(path)["strain"][1][-1])
    return last - float(read_summary(path)["strain_averaged"])


def read_observables(path) -> dict:
    """{name: (time, value)} for every observable series."""
    with open_run(path) as f:
        return {k: (f["observables"][k]["time"][:], f["observables"][k]["value"][:])
                for k in f["observables"]}


def frame_count(path) -> int:
    with open_run(path) as f:
        g = f["particles/grains"]
        return int(g["position/value"].shape[0]) if "position" in g else 0


def read_frame(path, index: int = -1) -> Frame:
    """Frame ``index`` (negative counts from the end) as a :class:`Frame`."""
    with open_run(path) as f:
        g = f["particles/grains"]
        if "position" not in g or g["position/value"].shape[0] == 0:
            raise RunFileError(f"{path} holds no frames")
        count = g["position/value"].shape[0]
        if not -count <= index < count:
            raise RunFileError(f"{path} has {count} frames: frame {index} does not exist")
        k = index % count
        edges = g["box/edges/value"][min(k, g["box/edges/value"].shape[0] - 1)]
        # the shear rate is fixed per run: strain = gamma_dot * time since the onset
        strain = float(f["parameters"].attrs.get("shear_rate", np.nan)) * float(g["position/time"][k])
        return Frame(
            position=g["position/value"][k],
            diameter=g["diameter"][:],
            box=Box.from_edges(edges),
            delta_z=g["delta_z/value"][k].astype(float),
            theta=g["theta/value"][k],
            velocity=g["velocity/value"][k],
            time=float(g["position/time"][k]),
            strain=strain,
            step=int(g["position/step"][k]),
        )


def read_config_text(path) -> str:
    with open_run(path) as f:
        return str(as_str(f["parameters/config"][()]))
