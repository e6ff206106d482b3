"""The active model term by term against theory: the body axis turning with the spin, the
active force along it, the spin in the contact slip, the locostat, the barostat in both
stress readings, the kinetic stress and the ramped onset (docs/model.md 2-6)."""

import math

import numpy as np
import pytest

from activegran import config, observables, units
from activegran.engine import MODE_SHEAR, Q
from tests.conftest import make_engine

K = 1e4


def _advance(e, steps):
    e.advance(steps)
    return steps * e.dt


# ------------------------------------------------------------------ free active disk
@pytest.mark.parametrize("w0", [2.5, 40.0])   # a turn of 1e-3 and of 1.6e-2 rad a step
def test_free_disk_turns_with_its_spin_and_is_pushed_along_its_axis(w0):
    """theta = theta0 + w0 t, and u, x follow the force F e(theta(t)) turning with the body:
    u(t) = (F / (m w0)) (sin th - sin th0, cos th0 - cos th); the axis the force reads is
    turned every step (series below SMALL_TURN a step, cos and sin above)."""
    theta0, force = 0.3, 0.5
    e = make_engine([[0.0, 0.0]], [[0.0, 0.0]], [1.0], (12.0, 12.0), force=force,
                    theta=[theta0], omega=[w0])
    t = _advance(e, 3000)
    m = math.pi / 4
    th = theta0 + w0 * t
    assert e.theta.to_numpy()[0, 0] == pytest.approx(th, rel=1e-11)
    assert e.omega.to_numpy()[0, 0] == w0
    c = force / (m * w0)
    u = c * np.array([math.sin(th) - math.sin(theta0), math.cos(theta0) - math.cos(th)])
    x = c * np.array([(math.cos(theta0) - math.cos(th)) / w0 - math.sin(theta0) * t,
                      (math.sin(theta0) - math.sin(th)) / w0 + math.cos(theta0) * t])
    tol = 1e-6 * (w0 / 2.5) ** 2   # the kick's error, second order in the turn a step
    np.testing.assert_allclose(e.u.to_numpy()[0, 0], u, rtol=tol, atol=1e-9)
    np.testing.assert_allclose(e.x.to_numpy()[0, 0], x, rtol=tol, atol=1e-9)
    np.testing.assert_allclose(e.force.to_numpy()[0, 0], force * np.array([math.cos(th), math.sin(th)]),
                               rtol=1e-9, atol=1e-12)
    assert np.linalg.norm(e.axis.to_numpy()[0, 0]) == pytest.approx(1.0, abs=1e-15)


# ------------------------------------------------------------------ spin in the contact slip
def pressed_pair(omega, friction=0.4, u=((0.0, 0.0), (0.0, 0.0)), along=(1.0, 0.0)):
    """Two unit disks overlapping by 0.01 along ``along``, elastic normal law."""
    n = np.asarray(along, float)
    x = [list(0.495 * n), list(-0.495 * n)]
    return make_engine(x, list(u), [1.0, 1.0], (12.0, 12.0), restitution=1.0, friction=friction,
                       omega=list(omega))


def energy(e):
    e.observe()
    m, u = e.mass.to_numpy()[0], e.u.to_numpy()[0]
    inertia, w = e.inertia.to_numpy()[0], e.omega.to_numpy()[0]
    return (0.5 * np.sum(m * np.sum(u**2, axis=1)) + 0.5 * np.sum(inertia * w**2)
            + e.elastic_energy()[0])


def angular_momentum(e):
    m, x, u = e.mass.to_numpy()[0], e.x.to_numpy()[0], e.u.to_numpy()[0]
    return np.sum(m * (x[:, 0] * u[:, 1] - x[:, 1] * u[:, 0])) + np.sum(
        e.inertia.to_numpy()[0] * e.omega.to_numpy()[0])


def test_counter_rotating_disks_roll_without_slip():
    """Spins (w, -w) move the two contact points together: no tangential force, through the
    whole collision, and the spins come out as they went in."""
    w = 4.0
    e = pressed_pair((w, -w))
    e0 = energy(e)
    e.step()
    assert np.all(e.neighbours.xi.to_numpy()[0] == 0.0) and np.all(e.torque.to_numpy()[0] == 0.0)
    e.advance(400)
    assert e.contacts.to_numpy()[0].tolist() == [0, 0]   # they have separated
    np.testing.assert_array_equal(e.omega.to_numpy()[0], [w, -w])
    assert np.all(e.u.to_numpy()[0][:, 1] == 0.0)        # pushed along the line of centres only
    assert energy(e) == pytest.approx(e0, rel=1e-3)


def test_co_rotating_disks_slip_and_dissipate():
    """Spins (w, w) slide the surfaces past each other at 2 w a: the tangential force opposes
    the spins (both slow down), energy is lost, angular momentum is kept."""
    w = 4.0
    e = pressed_pair((w, w))
    e0, l0 = energy(e), angular_momentum(e)
    e.step()
    dt, arm = e.dt, 0.5 - 0.005
    xi = e.neighbours.xi.to_numpy()[0]
    # the first increment of the history: v_t dt with v_t = -(w a + w a) (docs/model.md)
    assert xi[0, 0] == pytest.approx(-2 * w * arm * dt, rel=1e-3)
    assert np.all(e.torque.to_numpy()[0] < 0)   # opposes w > 0 on both disks
    e.advance(400)
    assert e.contacts.to_numpy()[0].tolist() == [0, 0]
    assert np.all(e.omega.to_numpy()[0] < w)
    assert energy(e) < 0.9 * e0
    assert angular_momentum(e) == pytest.approx(l0, rel=1e-9)


def test_disk_rolling_over_another_does_not_slip():
    """A disk on top of a resting one, moving right at v and turning clockwise at v / a (a
    wheel rolling right): its contact point is at rest, so no tangential history grows; with
    the spin reversed the surfaces slide at 2 v."""
    v, arm = 0.2, 0.5 - 0.005
    rows = []
    for spin in (-v / arm, v / arm):
        e = pressed_pair((spin, 0.0), u=((v, 0.0), (0.0, 0.0)), along=(0.0, 1.0))
        e.step()
        rows.append(abs(e.neighbours.xi.to_numpy()[0, 0, 0]))
    slipping = 2 * v * e.dt
    assert rows[1] == pytest.approx(slipping, rel=1e-3)
    assert rows[0] < 1e-3 * slipping


# ------------------------------------------------------------------ locostat
def free_grains(u, **kw):
    """Four grains far apart (no contacts) with velocities u."""
    x = [[-3.0, -3.0], [3.0, -3.0], [-3.0, 3.0], [3.0, 3.0]]
    return make_engine(x, u, [1.0, 0.9, 1.1, 1.0], (12.0, 12.0), **kw)


@pytest.mark.parametrize("reading, constant", [("time", 5e-3), ("rate", 200.0)])
def test_locostat_relaxes_velocity_and_excursion_by_the_documented_factor(reading, constant):
    """With T = constant (time) or 1/constant (rate) and a = exp(-dt/T): v_cm(n) = a^n v0,
    and the centre of mass, moving at the corrected velocity, stands at n dt a^(n+1) v0."""
    cfg = config.load(overrides={"locostat.reading": reading, "locostat.constant": constant})
    loco_time = units.derive(cfg).locostat_time
    assert loco_time == pytest.approx(5e-3)
    v0 = np.array([0.3, -0.2])
    rng = np.random.default_rng(4)
    u = v0 + rng.normal(0, 0.05, (4, 2))
    e = free_grains(u)
    m = e.mass.to_numpy()[0]
    v0 = (m[:, None] * u).sum(axis=0) / m.sum()
    x0 = (m[:, None] * e.x.to_numpy()[0]).sum(axis=0) / m.sum()
    e.set_system(0, loco_time=loco_time)
    a = math.exp(-e.dt / loco_time)
    for n in (1, 2, 10, 40):
        e.advance(n - int(e.steps[0]))
        inst = e.instant()[0]
        np.testing.assert_allclose(inst[[Q.velocity_cm_x, Q.velocity_cm_y]], a**n * v0,
                                   rtol=1e-9, atol=1e-15)
        com = (m[:, None] * e.x.to_numpy()[0]).sum(axis=0) / m.sum() - x0
        np.testing.assert_allclose(com, n * e.dt * a ** (n + 1) * v0, rtol=1e-6, atol=1e-14)


# ------------------------------------------------------------------ barostat
def square_lattice(overlap, side=4, spacing_x=1.05):
    """side x side unit disks, touching only their neighbours above and below, overlapping
    by ``overlap``: sigma_yy = k_n overlap / spacing_x exactly (docs/model.md 6), whatever L_y."""
    a_y = 1.0 - overlap
    xs = (np.arange(side) + 0.5) * spacing_x - side * spacing_x / 2
    ys = (np.arange(side) + 0.5) * a_y - side * a_y / 2
    x = np.array([(p, q) for p in xs for q in ys])
    e = make_engine(x, np.zeros_like(x), np.ones(len(x)), (side * spacing_x, side * a_y),
                    restitution=1.0, friction=0.4, max_box=(8.0, 8.0))
    return e, a_y


@pytest.mark.slow
@pytest.mark.parametrize("total", [0, 1])
def test_barostat_step_and_pressure_relaxation_on_a_lattice(total):
    """One step: L_y' = L_y exp(c (s - P) dt), c = 1/(K P T_b), s = sigma_yy (+ kinetic_yy,
    here 0).  Then s - P decays as exp(-t / tau), tau = K P T_b / K_eff with the lattice's
    modulus K_eff = -L_y d sigma_yy / d L_y = k_n a_y / a_x."""
    e, a_y = square_lattice(2e-4)
    modulus, relax = 10.0, 37.5     # tau of about 100 steps
    coef = 1.0 / (modulus * 1.0 * relax)
    e.set_system(0, baro_coef=coef, baro_total=total)
    s0 = e.instant()[0, Q.sigma_yy]
    assert s0 == pytest.approx(K * 2e-4 / 1.05, rel=1e-9)   # by hand
    ly0 = float(e.ly[0])
    e.step()
    assert float(e.ly[0]) == pytest.approx(ly0 * math.exp(coef * (s0 - 1.0) * e.dt), rel=1e-13)
    excess = [e.instant()[0, Q.sigma_yy] - 1.0]
    for _ in range(300):
        e.step()
        excess.append(e.instant()[0, Q.sigma_yy] - 1.0)
    tau = modulus * 1.0 * relax / (K * a_y / 1.05)
    decay = -np.polyfit(np.arange(len(excess)) * e.dt, np.log(excess), 1)[0]
    assert 1.0 / decay == pytest.approx(tau, rel=0.02)
    assert excess[-1] < 0.1 * excess[0]


def test_barostat_holds_the_total_stress_of_a_gas_only_when_asked():
    """An ideal gas (no contacts): the contact stress is 0, so with stress = contact the box
    shrinks as exp(-c P t); with stress = total it holds the kinetic stress
    sum m v_y^2 / S at P, which relaxes with tau = K T_b (K_eff = P for a gas)."""
    pressure = 0.01
    m = np.pi / 4 * np.array([1.0, 0.9, 1.1, 1.0]) ** 2
    u = np.array([[0.0, 0.6], [0.0, -0.6], [0.1, 0.5], [-0.1, -0.5]])
    u[:, 1] -= np.sum(m * u[:, 1]) / m.sum()   # at rest on average
    u *= math.sqrt(0.99 * pressure * 144.0 / np.sum(m * u[:, 1] ** 2))   # 1 % below P
    shrink, hold = (free_grains(u, pressure=pressure) for _ in range(2))
    modulus, relax = 1.0, 0.04      # tau = K T_b of about 100 steps
    coef = 1.0 / (modulus * pressure * relax)
    for e, total in ((shrink, 0), (hold, 1)):
        e.set_system(0, baro_coef=coef, baro_total=total)
    kin = hold.instant()[0, Q.kinetic_yy]
    assert kin == pytest.approx(np.sum(m * u[:, 1] ** 2) / 144.0, rel=1e-12)   # by hand
    ly = 12.0
    for e in (shrink, hold):
        e.step()
    assert float(shrink.ly[0]) == pytest.approx(ly * math.exp(-coef * pressure * shrink.dt), rel=1e-13)
    assert float(hold.ly[0]) == pytest.approx(ly * math.exp(coef * (kin - pressure) * hold.dt),
                                              rel=1e-13)
    excess = []
    for _ in range(200):
        hold.step()
        excess.append(hold.instant()[0, Q.kinetic_yy] - pressure)
    excess = np.array(excess)
    decay = -np.polyfit(np.arange(len(excess)) * hold.dt, np.log(excess / excess[0]), 1)[0]
    assert 1.0 / decay == pytest.approx(modulus * relax, rel=0.02)


# ------------------------------------------------------------------ kinetic stress
def test_kinetic_stress_of_known_velocities():
    """kinetic_ab = (1/S) [sum m w_a w_b - M V_a V_b], w = u - gamma_dot y x, V = sum m w / M."""
    rate = 0.5
    x = np.array([[-3.0, -3.0], [3.0, -3.0], [-3.0, 3.0], [3.0, 3.0]])
    u = np.array([[0.1, 0.2], [-0.3, 0.0], [0.0, -0.4], [0.2, 0.1]])
    u[:, 0] += rate * x[:, 1]
    e = free_grains(u, shear_rate=rate)
    inst = e.instant()[0]
    m = np.pi / 4 * np.array([1.0, 0.81, 1.21, 1.0])
    w = np.array([[0.1, 0.2], [-0.3, 0.0], [0.0, -0.4], [0.2, 0.1]])
    mv = (m[:, None] * w).sum(axis=0)
    big_m, area = m.sum(), 144.0
    for key, a, b in (("kinetic_xx", 0, 0), ("kinetic_xy", 0, 1), ("kinetic_yy", 1, 1)):
        hand = (np.sum(m * w[:, a] * w[:, b]) - mv[a] * mv[b] / big_m) / area
        assert inst[getattr(Q, key)] == pytest.approx(hand, rel=1e-12, abs=1e-16), key
    np.testing.assert_allclose(inst[[Q.velocity_cm_x, Q.velocity_cm_y]], mv / big_m, rtol=1e-12)
    values = observables.from_means(inst, 1.0)
    assert values["mu_kinetic"] - values["mu"] == pytest.approx(-inst[Q.kinetic_xy], rel=1e-12)


# ------------------------------------------------------------------ onset
def test_ramped_onset_follows_the_ramp():
    """force_now = F min(1, strain / ramp_strain); the free disk feels exactly that."""
    rate, ramp, force = 2.0, 0.5, 0.8
    e = make_engine([[0.0, 0.0]], [[0.0, 0.0]], [1.0], (12.0, 12.0), shear_rate=rate,
                    theta=[0.7])
    e.set_system(0, mode=MODE_SHEAR, force_target=force, force_now=0.0, ramp_strain=ramp)
    for steps in (10, 200, 400, 800):
        e.advance(steps - int(e.steps[0]))
        strain = float(e.strain[0])
        expected = force * min(1.0, strain / ramp)
        assert float(e.force_now[0]) == pytest.approx(expected, rel=1e-12)
        np.testing.assert_allclose(e.force.to_numpy()[0, 0],
                                   expected * np.array([math.cos(0.7), math.sin(0.7)]), rtol=1e-12)
    assert float(e.strain[0]) > ramp and float(e.force_now[0]) == force
