"""A run file open for reading: :class:`RunFile`, the h5py object with one-line errors.

Damage inside a file (a bad B-tree, heap or object header, a member missing, data cut
short) reaches the reader as one :class:`RunFileError` naming the file and the member; a
file another process is writing, as :class:`RunFileInUse`.
Also how strings are stored in run files (:func:`text`, :func:`as_str`). :mod:`activegran.io`
opens run files (``open_run``) and re-exports these names. No Taichi here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


class RunFileError(ValueError):
    """A run file is missing, unreadable or not an activegran file (one-line message)."""


IN_USE = "is in use by another process"   # what RunFileInUse says after the path


class RunFileInUse(RunFileError):
    """A run file another process has open for writing (HDF5 could not lock it): not damaged,
    in use (``activegran`` exits with code 3).  ``pid``, ``host``: its writer, when the file
    names it (``/@writer_pid``, ``/@writer_host``) and it is still there."""

    def __init__(self, path, pid: int | None = None, host: str | None = None):
        who = f"an activegran run, pid {pid}" + (f" on {host}" if host else "") if pid else ""
        super().__init__(f"{path} {IN_USE}{f' ({who})' if who else ''}: "
                         "wait for it to finish (or stop it), then try again")
        self.path, self.pid, self.host = Path(path), pid, host

    def __reduce__(self):   # pickled (a worker's error) with its own arguments
        return type(self), (self.path, self.pid, self.host)


def _h5py():
    try:
        import h5py
    except ImportError as exc:  # pragma: no cover
        raise RunFileError("h5py is not installed: pip install h5py") from exc
    return h5py


def text(value) -> np.bytes_:
    """A string as stored in run files: fixed-length UTF-8 bytes.  Variable-length strings
    live in HDF5's global heap, and a damaged global heap can make HDF5 loop for ever."""
    return np.bytes_(str(value).encode("utf-8"))


def as_str(value):
    """What :func:`text` stored, back as ``str`` (other values unchanged)."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    return value


# Damage inside a file (a bad B-tree, heap or object header, a member missing, data cut
# short) comes out of h5py as KeyError, OSError, RuntimeError, ValueError, TypeError or
# IndexError, raised wherever a member is opened or read; RunFile turns them into one
# RunFileError naming the file and the member.
_H5_ERRORS = (KeyError, OSError, RuntimeError, ValueError, TypeError, IndexError)


def _detail(exc: BaseException) -> str:
    text = " ".join(str(exc).split()).strip("'\"")
    return text or type(exc).__name__


class RunFile:
    """A run file open for reading, or a group or dataset of it (what :func:`open_run` returns).

    It is used as the h5py object it wraps (``f["a/b"]``, ``in``, ``get``, iteration,
    ``attrs``, ``shape``, slicing, ``with``), but a member that is missing or damaged
    raises a one-line :class:`RunFileError` naming the file and the member instead of
    h5py's KeyError/OSError/RuntimeError.  ``.h5`` is the h5py object itself.
    """

    __slots__ = ("h5", "path", "name")

    def __init__(self, obj, path, name: str = "/"):
        self.h5, self.path, self.name = obj, Path(path), name

    def _read(self, what: str, fn, *args):
        try:
            return fn(*args)
        except RunFileError:
            raise
        except _H5_ERRORS as exc:
            raise RunFileError(
                f"{self.path} is damaged or incomplete: cannot read {what} ({_detail(exc)})"
            ) from None

    def _member(self, key) -> str:
        key = key.decode(errors="replace") if isinstance(key, bytes) else str(key)
        return key if key.startswith("/") else f"{self.name.rstrip('/')}/{key}"

    def _wrap(self, obj, name: str):
        h5py = _h5py()
        if isinstance(obj, (h5py.Group, h5py.Dataset)):
            return RunFile(obj, self.path, name)
        return obj

    def __getitem__(self, key):
        if isinstance(key, (str, bytes)):
            name = self._member(key)
            return self._wrap(self._read(name, self.h5.__getitem__, key), name)
        return self._read(self.name, self.h5.__getitem__, key)  # a dataset's values

    def get(self, key, default=None):
        name = self._member(key)
        return self._wrap(self._read(name, self.h5.get, key, default), name)

    def __contains__(self, key) -> bool:
        return self._read(self._member(key), self.h5.__contains__, key)

    def keys(self) -> list:
        return self._read(f"the members of {self.name}", list, self.h5)

    def __iter__(self):
        return iter(self.keys())

    def __len__(self) -> int:
        return self._read(self.name, len, self.h5)

    def values(self) -> list:
        return [self[k] for k in self.keys()]

    def items(self) -> list:
        return [(k, self[k]) for k in self.keys()]

    @property
    def attrs(self) -> _RunFileAttrs:
        return _RunFileAttrs(self)

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self[()], dtype=dtype)

    def __getattr__(self, attr):  # shape, dtype, ndim, size, maxshape, visititems, ...
        if attr.startswith("__") or attr in RunFile.__slots__:
            raise AttributeError(attr)
        return self._read(self.name, getattr, self.h5, attr)

    def __bool__(self) -> bool:
        return bool(self.h5)

    def __repr__(self) -> str:
        return f"<activegran run file {self.path} {self.name}>"

    def close(self):
        h5py = _h5py()
        (self.h5 if isinstance(self.h5, h5py.File) else self.h5.file).close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _RunFileAttrs:
    """The attributes of a :class:`RunFile` member, with the same one-line errors."""

    __slots__ = ("node",)

    def __init__(self, node: RunFile):
        self.node = node

    def _read(self, fn, *args):
        return self.node._read(f"the attributes of {self.node.name}", fn, *args)

    def __getitem__(self, key):
        return as_str(self._read(self.node.h5.attrs.__getitem__, key))

    def get(self, key, default=None):
        return as_str(self._read(self.node.h5.attrs.get, key, default))

    def __contains__(self, key) -> bool:
        return self._read(self.node.h5.attrs.__contains__, key)

    def keys(self) -> list:
        return self._read(list, self.node.h5.attrs)

    def __iter__(self):
        return iter(self.keys())

    def __len__(self) -> int:
        return len(self.keys())

    def items(self) -> list:
        return [(k, self[k]) for k in self.keys()]
