"""The contact law: a stateless function of constants, per-contact inputs and history.

docs/model.md section 3, after LAMMPS GRANULAR (``hooke`` normal, ``linear_history``
tangential with the Coulomb rescale of the stored history inside the law).

In 2-D the tangent "plane" of a contact is the line along
``t = (-n_y, n_x)``, so the accumulated tangential displacement is one signed
scalar ``xi`` along ``t``.  Storing it as a scalar is exactly the projection back
into the tangent plane that preserves its magnitude as the contact rotates.
"""

import numpy as np
import taichi as ti

# the law's settable constants, in the order an engine stores them (one field of the engine's
# precision: changing them needs no recompile), the last the share of the overlap taken off
# the torque lever arms; LEVER_ARMS: contact.lever_arm -> that share
LAW_CONSTANTS = ("normal_stiffness", "tangential_stiffness", "friction", "damping_ratio",
                 "arm_overlap_share")
LEVER_ARMS = {"contact_point": 1.0, "radius": 0.0}


def law_values(normal_stiffness, tangential_stiffness, friction, damping_ratio,
               lever_arm="contact_point") -> tuple:
    """The values of :data:`LAW_CONSTANTS` for these settings."""
    return (float(normal_stiffness), float(tangential_stiffness), float(friction),
            float(damping_ratio), LEVER_ARMS[lever_arm])


_AT = {name: k for k, name in enumerate(LAW_CONSTANTS)}


@ti.func
def law_from(values: ti.template()):
    """The contact constants of a field holding :data:`LAW_CONSTANTS`, as a struct of the
    field's type (the engine's precision): k_n, k_t [P], Coulomb mu_p, damping ratio
    b = beta/w0 and the tangential compliance 1/k_t (0 when k_t = 0)."""
    kt = values[ti.static(_AT["tangential_stiffness"])]
    compliance = 0.0   # the engine's precision: Taichi's default float type
    if kt > 0.0:
        compliance = 1.0 / kt
    return ti.Struct(normal_stiffness=values[ti.static(_AT["normal_stiffness"])],
                     tangential_stiffness=kt,
                     friction=values[ti.static(_AT["friction"])],
                     damping_ratio=values[ti.static(_AT["damping_ratio"])],
                     tangential_compliance=compliance)


@ti.func
def arm_share(values: ti.template()):
    """The share of the overlap taken off the lever arms, from a field of
    :data:`LAW_CONSTANTS`."""
    return values[ti.static(_AT["arm_overlap_share"])]


# The law's parts, each a ``ti.func`` with a numpy twin of the same arithmetic (``*_np``, for
# tests and for reading a contact by hand; tests/test_contact.py holds them bit for bit).
@ti.func
def normal_force(law, overlap, normal_rate, reduced_mass):
    """Normal spring ``k_n delta`` and dashpot ``-gamma_n (u . n)``, ``gamma_n = 2 b sqrt(k_n
    m_eff)`` (:func:`activegran.units.damping_ratio`), their sum clipped at 0 (never
    attractive; docs/model.md 3, normal)."""
    gamma_n = 2.0 * law.damping_ratio * ti.sqrt(law.normal_stiffness * reduced_mass)
    return ti.max(law.normal_stiffness * overlap - gamma_n * normal_rate, 0.0)


def normal_force_np(law, overlap, normal_rate, reduced_mass):
    gamma_n = 2.0 * law["damping_ratio"] * np.sqrt(law["normal_stiffness"] * reduced_mass)
    return np.maximum(law["normal_stiffness"] * overlap - gamma_n * normal_rate, 0.0)


@ti.func
def tangential_spring(law, xi, tangential_rate, dt):
    """The tangential spring with history: ``xi <- xi + v_t dt``, ``f_t = -k_t xi``
    (docs/model.md 3, tangential).  Returns ``(f_t, xi_new)``."""
    xi_new = xi + tangential_rate * dt
    return -law.tangential_stiffness * xi_new, xi_new


def tangential_spring_np(law, xi, tangential_rate, dt):
    xi_new = xi + tangential_rate * dt
    return -law["tangential_stiffness"] * xi_new, xi_new


@ti.func
def coulomb(law, ft, xi, fn):
    """Coulomb's limit ``|f_t| <= mu_p f_n``: above it the history is rescaled so that
    ``|f_t| = mu_p f_n`` (docs/model.md 3, Coulomb).  Returns ``(f_t, xi, sliding)``."""
    limit = law.friction * fn
    sliding = 0
    if ti.abs(ft) > limit:
        sliding = 1
        sign = 1.0
        if xi < 0.0:
            sign = -1.0
        xi = sign * limit * law.tangential_compliance
        ft = -law.tangential_stiffness * xi
    return ft, xi, sliding


def coulomb_np(law, ft, xi, fn):
    limit = law["friction"] * fn
    sliding = np.abs(ft) > limit
    xi_s = np.where(xi < 0.0, -1.0, 1.0) * limit * law["tangential_compliance"]
    xi = np.where(sliding, xi_s, xi)
    ft = np.where(sliding, -law["tangential_stiffness"] * xi, ft)
    return ft, xi, sliding.astype(np.int32)


@ti.func
def evaluate(law, overlap, normal_rate, tangential_rate, reduced_mass, xi, dt):
    """One contact: returns (f_n, f_t, xi_new, sliding).

    overlap: delta = (d_i + d_j)/2 - |r_ij| > 0
    normal_rate: (u_i - u_j) . n, n = r_ij/|r_ij| (negative when approaching)
    tangential_rate: relative tangential velocity at the contact point along t
    The parts: :func:`normal_force`, :func:`tangential_spring`, :func:`coulomb`.
    """
    fn = normal_force(law, overlap, normal_rate, reduced_mass)
    ft, xi_new = tangential_spring(law, xi, tangential_rate, dt)
    ft, xi_new, sliding = coulomb(law, ft, xi_new, fn)
    return fn, ft, xi_new, sliding


def evaluate_np(law, overlap, normal_rate, tangential_rate, reduced_mass, xi, dt):
    fn = normal_force_np(law, overlap, normal_rate, reduced_mass)
    ft, xi_new = tangential_spring_np(law, xi, tangential_rate, dt)
    ft, xi_new, sliding = coulomb_np(law, ft, xi_new, fn)
    return fn, ft, xi_new, sliding


def law_np(values) -> dict:
    """:func:`law_from`'s struct for the numpy twins, from the values of
    :data:`LAW_CONSTANTS`."""
    v = dict(zip(LAW_CONSTANTS, (float(x) for x in values)))
    kt = v["tangential_stiffness"]
    return dict(v, tangential_compliance=1.0 / kt if kt > 0.0 else 0.0)


@ti.func
def touching(dr, touch):
    """Whether two disks at r_ij = dr with radii adding up to ``touch`` overlap."""
    dist2 = dr.norm_sqr()
    return dist2 < touch * touch and dist2 > 0.0


@ti.func
def pair_force(law, share, dr, radius_i, radius_j, du, dp, wi, wj, mi, mj, xi, dt):
    """The force of j on i of a touching pair (docs/model.md section 3), seen from i.

    share: the share of the overlap taken off the lever arms (:func:`arm_share`);
    dr: r_ij through the image the pair is listed with; du, dp: u_i - u_j at the half step
    and predicted at the full step, the image's velocity taken off; wi, wj: spins; xi: the
    pair's tangential history; dt: its increment's time step (0: evaluate only).  With
    ``n = r_ij/|r_ij|``, ``t = (-n_y, n_x)`` and lever arms ``a = d/2 - share * delta/2``,
    the relative tangential velocity at the contact point is
    ``v_t = du . t - (w_i a_i + w_j a_j)``.  Returns ``(f_ij, a_i f_t, a_j f_t, xi_new,
    sliding, overlap delta)``: the torques on i and j are ``-a_i f_t`` and ``-a_j f_t``
    (handed out as the products, which the caller subtracts; the force on j is ``-f_ij``).
    The engine calls it with i the lower-numbered grain of the pair, whichever grain asks
    (:meth:`activegran.forces.Forces._pair`).
    """
    dist2 = dr.norm_sqr()
    touch = radius_i + radius_j
    inv_dist = 1.0 / ti.sqrt(dist2)
    dist = dist2 * inv_dist
    n = dr * inv_dist
    t = ti.Vector([-n[1], n[0]])
    half = 0.5 * (touch - dist) * share
    arm_i = radius_i - half
    arm_j = radius_j - half
    vt = du.dot(t) - (wi * arm_i + wj * arm_j)
    m_eff = mi * mj / (mi + mj)
    fn, ft, xi_new, sliding = evaluate(law, touch - dist, dp.dot(n), vt, m_eff, xi, dt)
    return fn * n + ft * t, arm_i * ft, arm_j * ft, xi_new, sliding, touch - dist


def pair_force_np(law, share, dr, radius_i, radius_j, du, dp, wi, wj, mi, mj, xi, dt):
    """:func:`pair_force`'s numpy twin, for arrays of pairs (vectors along the last axis)."""
    dr, du, dp = (np.asarray(a, dtype=float) for a in (dr, du, dp))
    dist2 = dr[..., 0] * dr[..., 0] + dr[..., 1] * dr[..., 1]
    touch = radius_i + radius_j
    inv_dist = 1.0 / np.sqrt(dist2)
    dist = dist2 * inv_dist
    n = dr * inv_dist[..., None]
    t = np.stack([-n[..., 1], n[..., 0]], axis=-1)
    half = 0.5 * (touch - dist) * share
    arm_i = radius_i - half
    arm_j = radius_j - half
    vt = (du[..., 0] * t[..., 0] + du[..., 1] * t[..., 1]) - (wi * arm_i + wj * arm_j)
    m_eff = mi * mj / (mi + mj)
    fn, ft, xi_new, sliding = evaluate_np(law, touch - dist,
                                          dp[..., 0] * n[..., 0] + dp[..., 1] * n[..., 1],
                                          vt, m_eff, xi, dt)
    f = fn[..., None] * n + ft[..., None] * t
    return f, arm_i * ft, arm_j * ft, xi_new, sliding, touch - dist


@ti.func
def elastic_energy_half(law, overlap, xi):
    """Half the elastic energy of a touching pair, k_n delta^2/2 + k_t xi^2/2 (each side of
    the pair adds its half)."""
    return 0.25 * law.normal_stiffness * overlap * overlap + 0.25 * law.tangential_stiffness * xi**2
