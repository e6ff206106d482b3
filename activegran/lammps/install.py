"""Finding and checking a LAMMPS install for the comparison (``scripts/compare_lammps.py``):
the ``lmp`` executable, ``mpirun``, the packages the model needs, and the environment of a
process that loads ``liblammps``.
"""

import os
import re
import shutil
import subprocess
import sysconfig
from pathlib import Path

from activegran.lammps import INSTALL_HINT, CompareError


def find_lammps(explicit: str | None) -> str:
    """The ``lmp`` executable: --lmp, else next to this Python, else on PATH."""
    if explicit:
        path = shutil.which(explicit) or (explicit if Path(explicit).exists() else None)
        if not path:
            raise CompareError(f"--lmp {explicit}: no such executable")
        return path
    scripts = Path(sysconfig.get_path("scripts"))
    for cand in (scripts / "lmp", shutil.which("lmp")):
        if cand and Path(cand).exists():
            return str(cand)
    raise CompareError(f"LAMMPS is not installed (no lmp executable): {INSTALL_HINT}")


def find_mpirun(lmp: str, explicit: str | None) -> str | None:
    """``mpirun`` of the mpich wheel (next to Python or lmp), else on PATH; None if absent."""
    if explicit:
        return shutil.which(explicit) or explicit
    for d in (Path(sysconfig.get_path("scripts")), Path(lmp).resolve().parent):
        for name in ("mpirun", "mpiexec"):
            if (d / name).exists():
                return str(d / name)
    return shutil.which("mpirun") or shutil.which("mpiexec")


def check_lammps(lmp: str, active: bool = False) -> str:
    """Version line; raises if GRANULAR or fix deform/pressure (EXTRA-FIX) is missing, or (an
    active run) fix propel/self (BROWNIAN) or the dipole atom style."""
    try:
        proc = subprocess.run([lmp, "-h"], capture_output=True, text=True, timeout=120)
    except OSError as exc:
        raise CompareError(f"cannot run {lmp}: {exc}; {INSTALL_HINT}") from None
    text = proc.stdout
    if "Large-scale Atomic/Molecular" not in text:
        raise CompareError(f"{lmp} -h did not answer like LAMMPS: {INSTALL_HINT}")
    styles = ("granular", "deform/pressure", "contact/atom", "enforce2d")
    if active:
        styles += ("propel/self", "dipole", "hybrid")
    for style in styles:
        if not re.search(rf"(^|\s){re.escape(style)}(\s|$)", text, re.M):
            raise CompareError(f"{lmp} lacks the style {style!r} (GRANULAR / EXTRA-FIX / "
                               f"BROWNIAN / DIPOLE packages): "
                               f"{INSTALL_HINT}")
    m = re.search(r"Large-scale Atomic/Molecular Massively Parallel Simulator - (.+)", text)
    return m.group(1).strip() if m else "unknown version"


def lammps_library_env() -> dict:
    """The environment of a process that loads liblammps: the mpich wheel's libmpi on
    LD_LIBRARY_PATH (what the wheel's ``lmp`` launcher adds too), one OpenMP thread."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    try:
        from importlib import metadata

        libs = [p.locate() for p in metadata.files("mpich") or [] if "libmpi.so" in str(p)]
    except Exception:   # noqa: BLE001 -- no mpich wheel: the system's MPI, if any
        libs = []
    if libs:
        d = str(Path(libs[0]).resolve().parent)
        env["LD_LIBRARY_PATH"] = ":".join(v for v in (env.get("LD_LIBRARY_PATH"), d) if v)
    return env
