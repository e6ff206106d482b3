"""Conservation laws of the integrator (docs/model.md 5)."""

import numpy as np
import pytest

from tests.conftest import make_engine, tol


def dense_gas(n=36, box=7.0, seed=0, speed=0.3):
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    grid = (np.arange(side) + 0.5) * box / side - box / 2
    x = np.array([(a, b) for a in grid for b in grid])[:n] + rng.uniform(-0.05, 0.05, (n, 2))
    u = rng.normal(0, speed, (n, 2))
    u -= u.mean(axis=0)
    d = rng.uniform(1.0, 1.15, n)
    return x, u, d


def total_energy(e):
    e.observe()
    m = e.mass.to_numpy()[0]
    u = e.u.to_numpy()[0]
    kin = 0.5 * np.sum(m * np.sum(u**2, axis=1))
    rot = 0.5 * np.sum(e.inertia.to_numpy()[0] * e.omega.to_numpy()[0] ** 2)
    return kin + rot + e.elastic_energy()[0]


def test_energy_drift_without_damping_and_friction():
    x, u, d = dense_gas()
    # dt = t_c/100 (half the default): velocity Verlet's per-collision energy error is
    # O((w0 dt)^2) with a random sign, so the drift over 10^4 steps scales with dt^2
    m_eff = np.pi * d.min() ** 2 / 8
    dt = 0.01 * np.pi * np.sqrt(m_eff / 1e4)
    e = make_engine(x, u, d, (7.0, 7.0), restitution=1.0, friction=0.0, dt=dt)
    e0 = total_energy(e)
    contacts = 0
    for _ in range(100):
        for _ in range(100):
            e.step()
        contacts += int(e.contacts.to_numpy().sum())
    assert contacts > 100  # the gas really collides
    assert abs(total_energy(e) - e0) / e0 < 1e-4


def test_momentum_conserved_without_active_force():
    x, u, d = dense_gas(seed=1)
    e = make_engine(x, u, d, (7.0, 7.0), restitution=0.3, friction=0.4,
                    omega=np.random.default_rng(2).normal(0, 1, len(x)))
    m = e.mass.to_numpy()[0][:, None]
    p0 = (m * e.u.to_numpy()[0]).sum(axis=0)
    contacts = 0
    for _ in range(30):
        e.advance(100)
        contacts += int(e.contacts.to_numpy().sum())
    p1 = (m * e.u.to_numpy()[0]).sum(axis=0)
    np.testing.assert_allclose(p1, p0, atol=tol(1e-12, 1e-5))
    assert contacts > 20    # the gas really collides (contacts seen at 30 instants)


def test_active_force_pushes_centre_of_mass():
    """Sanity of the active term: one free grain accelerates at F/m along its axis."""
    e = make_engine([[0.0, 0.0]], [[0.0, 0.0]], [1.0], (6.0, 6.0), force=0.5,
                    theta=[np.pi / 3], max_box=(6.0, 6.0))
    steps = 1000
    for _ in range(steps):
        e.step()
    m = np.pi / 4
    expected = 0.5 / m * steps * e.dt * np.array([np.cos(np.pi / 3), np.sin(np.pi / 3)])
    np.testing.assert_allclose(e.u.to_numpy()[0, 0], expected, rtol=tol(1e-10, 1e-4))
    assert e.theta.to_numpy()[0, 0] == pytest.approx(np.pi / 3)
