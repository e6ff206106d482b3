"""Dimensionless numbers and the derived constants of a run (docs/model.md sections 1, 3, 5).

Mean diameter d = 1 is the length unit; ``rho`` and ``P`` come from the config.
No Taichi here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

MEAN_DIAMETER = 1.0


def grain_mass_inertia(diameter, density: float = 1.0, body: str = "disk"):
    """(m_i, M_i) of grains of ``diameter`` (docs/model.md section 2): a solid disk, m = rho pi
    d^2/4 and M = m d^2/8, or a solid sphere moving in the plane (what LAMMPS's granular
    styles are unless told otherwise), m = rho pi d^3/6 with d in units of the mean diameter,
    and M = m d^2/10."""
    d = np.asarray(diameter, dtype=float)
    if body == "sphere":
        m = density * np.pi * d**3 / (6 * MEAN_DIAMETER)
        return m, m * d**2 / 10
    if body != "disk":
        raise ValueError(f"body must be disk or sphere, not {body!r}")
    m = density * np.pi * d**2 / 4
    return m, m * d**2 / 8


def shear_rate(inertial_number: float, pressure: float = 1.0, density: float = 1.0) -> float:
    """gamma_dot = I sqrt(P/rho)/d  (docs/model.md section 1)."""
    return inertial_number * math.sqrt(pressure / density) / MEAN_DIAMETER


def active_force(activity: float, pressure: float = 1.0) -> float:
    """F = A P d  (docs/model.md section 1)."""
    return activity * pressure * MEAN_DIAMETER


def gamma_number(inertial_number, activity):
    """Gamma = I / sqrt(A): shear rate against activity (constant-volume view)."""
    return np.asarray(inertial_number) / np.sqrt(activity)


def fluidity(inertial_number, activity, mu):
    """G = sqrt(A) I / mu (constant-volume view)."""
    return np.sqrt(activity) * np.asarray(inertial_number) / np.asarray(mu)


# --- normal damping from the restitution coefficient (docs/model.md section 3) -----------------
#
# Per pair, x'' + 2 beta x' + w0^2 x = 0 during contact, w0^2 = k_n/m_eff and
# gamma_n = 2 beta m_eff.  "standard": the contact lasts until x = 0 again and
# e = exp(-pi b / sqrt(1 - b^2)), b = beta/w0.  The force k x + gamma x' is clipped at 0
# (never attractive), so the grains actually separate when it first vanishes, and the
# outgoing speed is then higher than the standard e.  "exact" picks b such that the
# clipped model restitutes e (cf. Schwager & Poeschel, Phys. Rev. E 2007).  The time
# integration adds an error of first order in dt that depends on where in a step the
# contact begins: for e = 0.1 and dt = t_c/100 ... t_c/15 the restitution of a head-on
# collision lies within about +-12 % of e (docs/model.md "Time step"; tests/test_contact.py
# converges it to 1 %).


def _trajectory(b: float, t: np.ndarray):
    """Overlap x and rate x' for w0 = 1, x(0) = 0, x'(0) = 1, damping ratio b."""
    lam = np.roots([1.0, 2.0 * b, 1.0]).astype(complex)
    if abs(lam[0] - lam[1]) < 1e-9:  # critical damping
        x = t * np.exp(-t)
        v = (1 - t) * np.exp(-t)
        return x, v
    l1, l2 = lam
    x = ((np.exp(l1 * t) - np.exp(l2 * t)) / (l1 - l2)).real
    v = ((l1 * np.exp(l1 * t) - l2 * np.exp(l2 * t)) / (l1 - l2)).real
    return x, v


def clipped_restitution(b: float) -> float:
    """Restitution of the never-attractive linear dashpot with damping ratio b = beta/w0."""
    if b <= 0:
        return 1.0
    # the force 2 b x' + x first vanishes at the root of a smooth function: bracket + bisect
    t = np.linspace(1e-9, 50.0, 200001)
    x, v = _trajectory(b, t)
    f = x + 2 * b * v
    idx = int(np.argmax(f < 0))
    lo, hi = t[idx - 1], t[idx]
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        xm, vm = _trajectory(b, np.array([mid]))
        if xm[0] + 2 * b * vm[0] > 0:
            lo = mid
        else:
            hi = mid
    _, v_end = _trajectory(b, np.array([0.5 * (lo + hi)]))
    return float(-v_end[0])


def standard_damping_ratio(e: float) -> float:
    """b = -ln e / sqrt(pi^2 + ln^2 e): the textbook linear spring-dashpot relation."""
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return -le / math.sqrt(math.pi**2 + le**2)


@lru_cache(maxsize=64)
def exact_damping_ratio(e: float) -> float:
    """b such that :func:`clipped_restitution` (b) = e (bisection; the map is monotone)."""
    if e >= 1.0:
        return 0.0
    lo, hi = 0.0, 50.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if clipped_restitution(mid) > e:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def damping_ratio(e: float, calibration: str) -> float:
    """Damping ratio b = beta/w0 from the restitution e (see the notes above)."""
    if calibration == "exact":
        return exact_damping_ratio(e)
    if calibration == "standard":
        return standard_damping_ratio(e)
    raise ValueError(f"unknown damping calibration {calibration!r}: use exact or standard")


@dataclass(frozen=True)
class Derived:
    """Constants that follow from a config (per system where they depend on I, A)."""

    shear_rate: float
    active_force: float
    time_step: float
    collision_time: float
    damping_ratio: float
    tangential_stiffness: float
    barostat_time: float
    locostat_time: float
    cutoff: float


def collision_time(cfg) -> float:
    """t_c = pi sqrt(m_eff/k_n) of the lightest possible pair (two grains of diameter_min),
    the undamped binary collision time."""
    m_min = float(grain_mass_inertia(cfg.system.diameter_min, cfg.system.density,
                                     cfg.system.body)[0])
    return math.pi * math.sqrt(m_min / 2 / cfg.contact.stiffness)


def derive(cfg) -> Derived:
    """Derived constants.  dt = time_step_fraction * t_c (:func:`collision_time`)."""
    s, c = cfg.system, cfg.contact
    t_c = collision_time(cfg)
    rate = shear_rate(cfg.flow.inertial_number, cfg.flow.pressure, s.density)
    if cfg.locostat.reading == "time":
        t_loc = cfg.locostat.constant
    else:
        t_loc = 1.0 / cfg.locostat.constant
    return Derived(
        shear_rate=rate,
        active_force=active_force(cfg.flow.activity, cfg.flow.pressure),
        time_step=cfg.run.time_step_fraction * t_c,
        collision_time=t_c,
        damping_ratio=damping_ratio(c.restitution, c.damping_calibration),
        tangential_stiffness=c.stiffness * c.stiffness_ratio,
        barostat_time=cfg.barostat.relaxation_strain / rate,
        locostat_time=t_loc,
        cutoff=s.diameter_max,
    )


def engine_settings(cfg, derived: Derived, max_box) -> dict:
    """The keywords of ``activegran.engine.EngineParameters`` for a batch of systems like
    ``cfg`` (their shared keys) whose boxes are at most ``max_box`` = (L_x, L_y)."""
    return dict(
        time_step=derived.time_step,
        normal_stiffness=cfg.contact.stiffness,
        tangential_stiffness=derived.tangential_stiffness,
        friction=cfg.contact.friction,
        damping_ratio=derived.damping_ratio,
        pressure=cfg.flow.pressure,
        skin=cfg.engine.skin,
        max_diameter=cfg.system.diameter_max,
        min_diameter=cfg.system.diameter_min,
        max_box=tuple(max_box),
        neighbour_capacity=cfg.engine.neighbour_capacity,
        histogram_bins=cfg.engine.histogram_bins,
        lever_arm=cfg.contact.lever_arm,
        parallel=cfg.engine.parallel,
    )
