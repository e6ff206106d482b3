"""One HDF5 file per run in H5MD layout (h5py); readers return plain numpy.

Layout (``SCHEMA_VERSION`` in ``/h5md@activegran_schema``)::

    /h5md                     H5MD 1.1 metadata (author, creator)
    /particles/grains/box     dimension=2, boundary=periodic; edges: time-dependent
                              (T, 2, 2) rows [[L_x, 0], [offset, L_y]] (Lees-Edwards)
    /particles/grains/{position, velocity}/value   (T, N, 2)
    /particles/grains/{theta, omega, delta_z, contact_count, sliding_count}/value (T, N)
    /particles/grains/{diameter, mass}             (N,) fixed
    /observables/<name>/{value, step, time}        (T,) series; kymograph: (T, W)
    /parameters               config (TOML text), version, git_commit, seed
    /summary/<key>            one scalar per steady-state result (+ <key>_err)

Every time-dependent dataset is chunked and resizable, and the file is flushed
after each append, so a reader sees every frame written before a crash.
No Taichi here.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from . import __version__
from .frame import Box, Frame

SCHEMA_VERSION = 1


class RunFileError(ValueError):
    """A run file is missing, unreadable or not an activegran file (one-line message)."""


def _h5py():
    try:
        import h5py
    except ImportError as exc:  # pragma: no cover
        raise RunFileError("h5py is not installed: pip install h5py") from exc
    return h5py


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


def _append(g, value, step, time):
    n = g["value"].shape[0]
    for key, v in (("value", value), ("step", step), ("time", time)):
        ds = g[key]
        ds.resize(n + 1, axis=0)
        ds[n] = v


class RunWriter:
    """Writes one system's run file.  Use as a context manager or call :meth:`close`."""

    def __init__(self, path, config_toml: str, seed: int, diameter, mass, attrs: dict | None = None):
        h5py = _h5py()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.f = h5py.File(self.path, "w")
        except OSError as exc:
            raise RunFileError(f"cannot write {self.path}: {exc}") from None
        f = self.f
        h = f.create_group("h5md")
        h.attrs["version"] = np.array([1, 1])
        h.attrs["activegran_schema"] = SCHEMA_VERSION
        h.create_group("author").attrs["name"] = "activegran user"
        c = h.create_group("creator")
        c.attrs["name"] = "activegran"
        c.attrs["version"] = __version__
        grains = f.create_group("particles/grains")
        box = grains.create_group("box")
        box.attrs["dimension"] = 2
        box.attrs["boundary"] = np.array([b"periodic", b"periodic"])
        box.attrs["lees_edwards"] = "image above shifted by edges[1,0] along x"
        grains.create_dataset("diameter", data=np.asarray(diameter, dtype="f8"))
        grains.create_dataset("mass", data=np.asarray(mass, dtype="f8"))
        p = f.create_group("parameters")
        p.create_dataset("config", data=config_toml)
        p.create_dataset("version", data=__version__)
        p.create_dataset("git_commit", data=git_commit())
        p.create_dataset("seed", data=int(seed))
        for k, v in (attrs or {}).items():
            p.attrs[k] = v
        f.create_group("observables")
        f.attrs["status"] = "running"
        self.n = len(diameter)
        f.flush()

    def append_frame(self, step, time, box: Box, arrays: dict):
        grains = self.f["particles/grains"]
        _append(_series(grains["box"], "edges", (2, 2), "f8"), box.edges(), step, time)
        shapes = {"position": ((self.n, 2), "f8"), "velocity": ((self.n, 2), "f8"),
                  "theta": ((self.n,), "f8"), "omega": ((self.n,), "f8"),
                  "delta_z": ((self.n,), "f4"), "contact_count": ((self.n,), "i2"),
                  "sliding_count": ((self.n,), "i2")}
        for name, (shape, dtype) in shapes.items():
            _append(_series(grains, name, shape, dtype), arrays[name], step, time)
        self.f.flush()

    def append_observables(self, step, time, values: dict):
        obs = self.f["observables"]
        for name, v in values.items():
            v = np.asarray(v)
            _append(_series(obs, name, v.shape, v.dtype if v.dtype.kind in "iu" else "f8"), v, step, time)
        self.f.flush()

    def write_summary(self, summary: dict, status: str = "complete"):
        g = self.f.require_group("summary")
        for k, v in summary.items():
            if k in g:
                del g[k]
            g.create_dataset(k, data=v)
        self.f.attrs["status"] = status
        self.f.flush()

    def set_status(self, status: str):
        self.f.attrs["status"] = status
        self.f.flush()

    def close(self):
        if self.f:
            self.f.close()
            self.f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ------------------------------------------------------------------------- readers
def open_run(path):
    """Open a run file read-only, with one-line errors for missing/corrupt/foreign files."""
    h5py = _h5py()
    p = Path(path)
    if not p.exists():
        raise RunFileError(f"{p} does not exist")
    try:
        f = h5py.File(p, "r")
    except OSError:
        raise RunFileError(f"{p} is not a readable HDF5 file (truncated or corrupt?)") from None
    if "h5md" not in f or f["h5md"].attrs.get("activegran_schema") is None:
        f.close()
        raise RunFileError(f"{p} is not an activegran run file (no /h5md activegran schema)")
    schema = int(f["h5md"].attrs["activegran_schema"])
    if schema != SCHEMA_VERSION:
        f.close()
        raise RunFileError(
            f"{p} has schema version {schema}; this activegran reads version {SCHEMA_VERSION}"
        )
    return f


def read_summary(path) -> dict:
    with open_run(path) as f:
        if "summary" not in f:
            raise RunFileError(f"{path} has no summary (run unfinished or failed)")
        return {k: f["summary"][k][()] for k in f["summary"]}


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
        v = f["parameters/config"][()]
        return v.decode() if isinstance(v, bytes) else str(v)
