"""The active forces' virial: unwrapped positions on the image lattice that moves with the flow,
and the stress readings built from the contact, kinetic and active parts."""

import numpy as np
import pytest

from activegran import observables
from activegran.engine import Q
from tests.conftest import make_engine


def test_unwrapped_positions_follow_free_flight_through_the_sheared_edge():
    """Free grains crossing the sheared edge again and again while the offset is wrapped
    several times: on the image lattice that moves with the flow a free grain keeps its
    velocity, so its unwrapped position is x0 + u0 t (the wrapped one jumps by L_y and by the
    offset at each crossing)."""
    rng = np.random.default_rng(7)
    lx = ly = 14.0
    n = 6
    x0 = np.stack([np.linspace(-6.0, 6.0, n), rng.uniform(-7, 7, n)], axis=1)
    rate = 2.0                      # the offset passes L_x/2 about 4 times
    u0 = np.zeros((n, 2))
    u0[:, 0] = rate * x0[:, 1] + rng.uniform(-3.0, 3.0, n)
    u0[1:, 1] = rng.choice([-1.0, 1.0], n - 1) * rng.uniform(15.0, 25.0, n - 1)
    e = make_engine(x0, u0, np.full(n, 0.3), (lx, ly), shear_rate=rate, max_box=(14.0, 14.0))
    resid, steps = [], 0
    for _ in range(30):
        e.advance(250)
        steps += 250
        resid.append(np.abs(e.unwrapped_positions()[0] - (x0 + u0 * steps * e.dt)).max(axis=1))
    images = e.image.to_numpy()[0]
    # a grain that met none of the others moves at u0 on the lattice: u + n_y gamma_dot L_y
    u = e.u.to_numpy()[0]
    u[:, 0] += images[:, 1] * rate * ly
    free = np.abs(u - u0).max(axis=1) < 1e-9
    assert free.sum() >= n - 1
    assert int(e.offset_wraps[0]) >= 2                 # the offset was wrapped
    assert np.abs(images[free, 1]).max() >= 2          # free grains came through the edge
    assert np.abs(images[free, 0]).max() >= 1
    assert np.max(np.array(resid)[:, free]) < 1e-8


@pytest.mark.slow
def test_active_virial_is_the_sum_over_unwrapped_positions():
    """inst active_ab = (F/S) sum_i e_i^a r_i^b (r unwrapped), swim_ab the same with r - r(0),
    checked against numpy after wraps, crossings and offset wraps, with contacts."""
    rng = np.random.default_rng(3)
    lx = ly = 8.0
    n = 24
    g = np.stack(np.meshgrid(np.arange(6), np.arange(4)), axis=-1).reshape(-1, 2)
    x = (g + 0.5) * [lx / 6, ly / 4] - [lx / 2, ly / 2] + rng.uniform(-0.1, 0.1, (n, 2))
    rate, force = 1.5, 2.0
    u = np.zeros((n, 2))
    u[:, 0] = rate * x[:, 1]
    u += rng.normal(0.0, 2.0, (n, 2))
    theta = rng.uniform(0, 2 * np.pi, n)
    e = make_engine(x, u, rng.uniform(0.9, 1.1, n), (lx, ly), shear_rate=rate, force=force,
                    theta=theta, friction=0.5, restitution=0.5, max_box=(8.0, 8.0))
    e.start_clock(0)
    start = e.unwrapped_positions()[0]
    np.testing.assert_array_equal(start, e.x.to_numpy()[0])
    e.advance(3000)
    assert int(e.offset_wraps[0]) != 0 and np.abs(e.image.to_numpy()[0]).max() >= 1
    assert e.contacts.to_numpy()[0].sum() > 0 or e.neighbours.rebuilds[0] > 0
    r = e.unwrapped_positions()[0]
    th = e.theta.to_numpy()[0]
    ev = np.stack([np.cos(th), np.sin(th)], axis=1)
    area = float(e.lx[0] * e.ly[0])
    inst = e.instant()[0]
    twin = observables.active_virial_np(ev, r, start, e.mass.to_numpy()[0], force, area)
    for name in ("active", "swim"):
        for c in ("xx", "xy", "yx", "yy"):
            assert inst[getattr(Q, f"{name}_{c}")] == pytest.approx(
                twin[f"{name}_{c}"], rel=1e-9, abs=1e-12), (name, c)
    assert inst[Q.active_xy] != pytest.approx(inst[Q.swim_xy], rel=1e-3)


def test_stress_readings_sum_their_parts():
    """pressure_R, mu_R, delta_sigma_R of each reading: its parts' sigma_yy / P, -sigma_xy / P,
    (sigma_xx - sigma_yy) / P."""
    inst = np.zeros(len(observables.INSTANT))
    parts = {"sigma": (1.1, -0.3, 0.95), "kinetic": (0.02, -0.01, 0.03),
             "active": (0.5, 0.2, -0.4), "swim": (0.07, 0.05, 0.06)}
    for p, (xx, xy, yy) in parts.items():
        for c, val in (("xx", xx), ("xy", xy), ("yy", yy)):
            inst[observables.INSTANT.index(f"{p}_{c}")] = val
    pressure = 2.0
    v = observables.from_means(inst, pressure)
    for name, members in (("ck", "sigma kinetic"), ("ca", "sigma active"),
                          ("cka", "sigma kinetic active"), ("cs", "sigma swim"),
                          ("cks", "sigma kinetic swim")):
        xx, xy, yy = np.sum([parts[m] for m in members.split()], axis=0)
        assert v[f"pressure_{name}"] == pytest.approx(yy / pressure)
        assert v[f"mu_{name}"] == pytest.approx(-xy / pressure)
        assert v[f"delta_sigma_{name}"] == pytest.approx((xx - yy) / pressure)
    assert v["mu_ck"] == pytest.approx(v["mu_kinetic"])
