"""``activegran export RUN.h5 -o RUN.gsd``: a run file's frames as a HOOMD GSD trajectory.

GSD (``pip install 'activegran[gsd]'``) is what OVITO, HOOMD-blue and freud read.  Every
saved frame of the run file becomes one GSD frame, in HOOMD's conventions:

- ``configuration/dimensions = 2``, ``configuration/step`` = the run's step count;
- ``configuration/box = [L_x, L_y, 0, xy, 0, 0]`` with the tilt ``xy = offset / L_y``: the
  Lees-Edwards cell is the parallelogram spanned by ``(L_x, 0)`` and ``(offset, L_y)``
  (the periodic image above is shifted by ``offset``), HOOMD's ``a_2 = (xy L_y, L_y, 0)``;
  ``L_z = 0`` is HOOMD's mark of a 2-D box;
- ``particles/position``: centred box, each grain moved by a multiple of ``(L_x, 0)`` into
  the tilted cell (fractional coordinates in ``[-1/2, 1/2)``), ``z = 0``;
- ``particles/orientation``: the body angle ``theta`` as the unit quaternion
  ``(cos theta/2, 0, 0, sin theta/2)`` (scalar first) about ``z``: the body ``x`` axis is
  ``e_i = (cos theta, sin theta)``;
- ``particles/velocity``: lab-frame velocity (affine part included), ``v_z = 0``;
- ``particles/diameter``, ``particles/mass``; one type, ``grain``;
- per-grain values OVITO reads as particle properties: ``log/particles/delta_Z``
  (``delta_Z_i = 3 + zeta_i - Z_i``), ``log/particles/omega`` (spin),
  ``log/particles/contacts`` and ``log/particles/sliding_contacts``;
- per frame: ``log/activegran/time`` [tau], ``log/activegran/strain``,
  ``log/activegran/offset`` [d].

GSD stores particle data in single precision.  The file is written under a temporary
name and renamed when complete, so a failed export leaves any earlier ``RUN.gsd`` alone.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from . import io

INSTALL = "pip install 'activegran[gsd]'"
SUFFIXES = (".gsd",)


class ExportError(ValueError):
    """An export that cannot be done (one-line message naming the fix)."""


def _gsd_hoomd():
    try:
        import gsd.hoomd
    except ImportError:
        raise ExportError(f"the export to GSD needs the gsd package: {INSTALL}") from None
    return gsd.hoomd


def add_export_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "export", help="a run file's frames as a GSD trajectory (OVITO, HOOMD, freud)",
        description="Write every saved frame of a run file as a HOOMD GSD trajectory "
                    f"(needs the gsd package: {INSTALL}).")
    p.add_argument("run_file", help="run file (H5MD) written by `activegran run`")
    p.add_argument("-o", "--output", metavar="OUT.gsd",
                   help="GSD file to write (default: the run file's name with .gsd)")
    p.add_argument("-q", "--quiet", action="store_true", help="no closing line")
    p.set_defaults(handler=export_main)
    return p


def quaternion(theta) -> np.ndarray:
    """(N, 4) unit quaternions ``(cos theta/2, 0, 0, sin theta/2)``: a turn by theta about z."""
    theta = np.asarray(theta, dtype=float)
    q = np.zeros(theta.shape + (4,))
    q[..., 0] = np.cos(theta / 2)
    q[..., 3] = np.sin(theta / 2)
    return q


def into_tilted_box(position, lx: float, ly: float, offset: float) -> np.ndarray:
    """Positions moved by multiples of ``(L_x, 0)`` into the tilted cell: HOOMD's fractional
    coordinate ``(x - xy y) / L_x`` in ``[-1/2, 1/2)``, ``xy = offset / L_y`` (y already in
    ``[-L_y/2, L_y/2)``)."""
    r = np.array(position, dtype=float, copy=True)
    xy = offset / ly
    r[..., 0] -= lx * np.floor((r[..., 0] - xy * r[..., 1]) / lx + 0.5)
    return r


def export_gsd(run_file, output) -> int:
    """Write every frame of ``run_file`` into the GSD file ``output``; returns the frame count."""
    hoomd = _gsd_hoomd()
    out = Path(output)
    if out.suffix.lower() not in SUFFIXES:
        raise ExportError(f"output {out} should end in .gsd")
    if not out.parent.is_dir():
        raise ExportError(f"cannot write {out}: the folder {out.parent} does not exist")
    tmp = out.with_name(out.name + ".new")
    with io.open_run(run_file) as f:
        g = f["particles/grains"]
        count = int(g["position/value"].shape[0]) if "position" in g else 0
        if count == 0:
            raise ExportError(f"{run_file} holds no frames: nothing to export")
        shear_rate = float(f["parameters"].attrs.get("shear_rate", np.nan))
        diameter = g["diameter"][:].astype(np.float32)
        mass = g["mass"][:].astype(np.float32)
        n = diameter.shape[0]
        edges = g["box/edges/value"]
        try:
            with hoomd.open(tmp, "w") as traj:
                for k in range(count):
                    e = edges[min(k, edges.shape[0] - 1)]
                    lx, ly, offset = float(e[0, 0]), float(e[1, 1]), float(e[1, 0])
                    time = float(g["position/time"][k])
                    fr = hoomd.Frame()
                    fr.configuration.step = int(g["position/step"][k])
                    fr.configuration.dimensions = 2
                    fr.configuration.box = [lx, ly, 0.0, offset / ly, 0.0, 0.0]
                    p = fr.particles
                    p.N = n
                    p.types = ["grain"]
                    p.typeid = np.zeros(n, dtype=np.uint32)
                    p.diameter = diameter
                    p.mass = mass
                    pos = np.zeros((n, 3))
                    pos[:, :2] = into_tilted_box(g["position/value"][k], lx, ly, offset)
                    p.position = pos
                    p.orientation = quaternion(g["theta/value"][k])
                    vel = np.zeros((n, 3))
                    vel[:, :2] = g["velocity/value"][k]
                    p.velocity = vel
                    fr.log = {
                        "particles/delta_Z": g["delta_z/value"][k].astype(np.float32),
                        "particles/omega": g["omega/value"][k].astype(np.float32),
                        "particles/contacts": g["contact_count/value"][k].astype(np.int32),
                        "particles/sliding_contacts": g["sliding_count/value"][k].astype(np.int32),
                        "activegran/time": np.array([time]),
                        "activegran/strain": np.array([shear_rate * time]),
                        "activegran/offset": np.array([offset]),
                    }
                    traj.append(fr)
            os.replace(tmp, out)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise ExportError(f"cannot write {out}: {exc.strerror or exc}") from None
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    return count


def export_main(args) -> int:
    run_file = Path(args.run_file)
    _gsd_hoomd()   # a missing package is named before anything is read
    out = Path(args.output) if args.output else run_file.with_suffix(".gsd")
    count = export_gsd(run_file, out)
    if not args.quiet:
        print(f"activegran export: {count} frame(s) of {run_file} -> {out}")
    return 0


__all__ = ["export_gsd", "quaternion", "into_tilted_box", "ExportError", "INSTALL"]
