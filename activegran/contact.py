"""The contact law: a stateless function of constants, per-contact inputs and history.

docs/model.md section 3, after LAMMPS GRANULAR (``hooke`` normal, ``linear_history``
tangential with the Coulomb rescale of the stored history inside the law).

In 2-D the tangent "plane" of a contact is the line along
``t = (-n_y, n_x)``, so the accumulated tangential displacement is one signed
scalar ``xi`` along ``t``.  Storing it as a scalar is exactly the projection back
into the tangent plane that preserves its magnitude as the contact rotates.
"""

import taichi as ti


@ti.dataclass
class ContactLaw:
    """Contact constants: k_n, k_t [P], Coulomb mu_p, damping ratio b = beta/w0."""

    normal_stiffness: ti.f64
    tangential_stiffness: ti.f64
    friction: ti.f64
    damping_ratio: ti.f64
    tangential_compliance: ti.f64  # 1/k_t (0 when k_t = 0)


@ti.func
def evaluate(
    law,
    overlap,
    normal_rate,
    tangential_rate,
    reduced_mass,
    xi,
    dt,
):
    """One contact: returns (f_n, f_t, xi_new, sliding).

    overlap: delta = (d_i + d_j)/2 - |r_ij| > 0
    normal_rate: (u_i - u_j) . n, n = r_ij/|r_ij| (negative when approaching)
    tangential_rate: relative tangential velocity at the contact point along t
    f_n = k_n delta - gamma_n (u . n), clipped at 0            (docs/model.md 3, normal)
    gamma_n = 2 b sqrt(k_n m_eff)                               (units.damping_ratio)
    xi <- xi + v_t dt;  f_t = -k_t xi                           (docs/model.md 3, tangential)
    |f_t| <= mu_p f_n, else xi rescaled to |f_t| = mu_p f_n     (docs/model.md 3, Coulomb)
    """
    gamma_n = 2.0 * law.damping_ratio * ti.sqrt(law.normal_stiffness * reduced_mass)
    fn = ti.max(law.normal_stiffness * overlap - gamma_n * normal_rate, 0.0)
    xi_new = xi + tangential_rate * dt
    ft = -law.tangential_stiffness * xi_new
    limit = law.friction * fn
    sliding = 0
    if ti.abs(ft) > limit:
        sliding = 1
        sign = 1.0
        if xi_new < 0.0:
            sign = -1.0
        xi_new = sign * limit * law.tangential_compliance
        ft = -law.tangential_stiffness * xi_new
    return fn, ft, xi_new, sliding
