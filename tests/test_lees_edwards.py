"""Lees-Edwards boundary: image shift and velocity jump; a dilute gas keeps the affine profile."""

import numpy as np

from activegran import geometry
from tests.conftest import make_engine


def test_crossing_the_top_shifts_position_and_velocity():
    lx, ly, rate = 8.0, 6.0, 0.5
    e = make_engine([[1.0, 2.99]], [[0.2, 1.0]], [1.0], (lx, ly), shear_rate=rate,
                    max_box=(8.0, 8.0))
    steps = 0
    while e.x.to_numpy()[0, 0, 1] > 0:  # until it has come through the bottom
        e.step()
        steps += 1
    offset = float(e.offset[0])
    x = e.x.to_numpy()[0, 0]
    u = e.u.to_numpy()[0, 0]
    # numpy twin of the unwrapped motion, wrapped with the final offset
    raw = np.array([1.0 + 0.2 * steps * e.dt, 2.99 + steps * e.dt])
    twin, twin_u = geometry.wrap(raw, np.array([0.2, 1.0]), lx, ly, offset, rate * ly)
    np.testing.assert_allclose(x, twin, atol=1e-6)
    np.testing.assert_allclose(u, twin_u, atol=1e-12)
    assert u[0] == 0.2 - rate * ly


def test_dilute_gas_keeps_affine_profile():
    rng = np.random.default_rng(5)
    lx = ly = 14.0
    n = 24
    x = rng.uniform(-7, 7, (n, 2))
    rate = 0.2
    u = np.zeros((n, 2))
    u[:, 0] = rate * x[:, 1]
    e = make_engine(x, u, np.full(n, 0.5), (lx, ly), shear_rate=rate, restitution=0.9,
                    max_box=(14.0, 14.0))
    samples = []
    for _ in range(40):
        for _ in range(250):
            e.step()
        xs, us = e.x.to_numpy()[0], e.u.to_numpy()[0]
        samples.append(us[:, 0] - rate * xs[:, 1])
    resid = np.abs(np.concatenate(samples))
    # the non-affine velocity stays zero when the gas does not collide
    assert np.median(resid) < 1e-9
    assert float(e.offset[0]) != 0.0
