"""The profile kymograph: space-time diagrams of the y profiles (docs/model.md 8).

Two panels share the strain axis: the area fraction ``phi(y, t)`` and the mean non-affine
velocity ``u_x(y, t) - gamma_dot y - v_cm`` in units of ``gamma_dot L_y`` (the velocity
difference across the cell), with ``y`` as a fraction of the cell's height (the profile's
layers stretch with the box); a strip above them marks the banded samples (a gas void spans
the whole width) and plots the gas fraction.  A gas band across the cell is a stripe of low
``phi`` along the strain axis.  matplotlib, no Taichi.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from activegran import io


def read_profiles(path) -> dict:
    """strain (T,), phi (T, bins), velocity (T, bins) in units of gamma_dot L_y, banded (T,)
    and gas fraction (T,) of a run file's samples."""
    with io.open_run(path) as f:
        obs = f["observables"]
        if "phi_profile" not in obs or obs["phi_profile/value"].shape[0] == 0:
            raise ValueError(f"{path} holds no profiles (observables/phi_profile): it was written "
                             "by an activegran before they were recorded, or holds no samples; "
                             "rerun it")
        rows = obs["phi_profile/value"].shape[0]

        def series(name):
            return np.asarray(obs[f"{name}/value"][:rows], dtype=float)

        rate = float(f["parameters"].attrs.get("shear_rate", np.nan))
        out = dict(strain=series("strain"), phi=series("phi_profile"),
                   velocity=series("velocity_profile"), banded=series("banded"),
                   gas=series("gas_fraction"), box_ly=series("box_ly"))
    out["velocity"] = out["velocity"] / (abs(rate) * out["box_ly"])[:, None]
    return out


def render_profile_kymograph(path, out, *, title: str = "", width: int = 1024) -> Path:
    """Write the profile kymograph of run file ``path`` as PNG ``out``; returns ``out``."""
    from matplotlib.figure import Figure

    p = read_profiles(path)
    strain = p["strain"]
    bins = p["phi"].shape[1]
    edges_t = np.concatenate([[strain[0] - 0.5 * (strain[1] - strain[0]) if strain.size > 1
                               else strain[0] - 0.5],
                              0.5 * (strain[1:] + strain[:-1]),
                              [strain[-1] + 0.5 * (strain[-1] - strain[-2]) if strain.size > 1
                               else strain[-1] + 0.5]])
    edges_y = np.linspace(-0.5, 0.5, bins + 1)
    fig = Figure(figsize=(10, 7), layout="constrained")
    top, mid, low = fig.subplots(3, 1, sharex=True, height_ratios=(1, 3, 3))
    top.fill_between(strain, 0, p["banded"], step="mid", color="0.8", label="banded")
    top.plot(strain, p["gas"], color="C3", lw=0.8, label="gas fraction")
    top.set_ylim(0, 1)
    top.set_ylabel("share")
    top.legend(loc="upper right", fontsize=7, ncols=2)
    if title:
        top.set_title(title)
    m1 = mid.pcolormesh(edges_t, edges_y, p["phi"].T, cmap="viridis", vmin=0, vmax=0.9,
                        shading="flat", rasterized=True)
    fig.colorbar(m1, ax=mid, label=r"$\phi(y)$")
    mid.set_ylabel(r"$y / L_y$")
    lim = float(np.nanpercentile(np.abs(p["velocity"]), 99)) if np.isfinite(p["velocity"]).any() else 1.0
    m2 = low.pcolormesh(edges_t, edges_y, p["velocity"].T, cmap="RdBu_r", vmin=-lim, vmax=lim,
                        shading="flat", rasterized=True)
    fig.colorbar(m2, ax=low, label=r"$(u_x - \dot\gamma y - v_{cm}) / (\dot\gamma L_y)$")
    low.set_ylabel(r"$y / L_y$")
    low.set_xlabel(r"strain $\dot\gamma t$")
    out = Path(out)
    fig.savefig(out, dpi=max(40, int(width) // 10))
    return out
