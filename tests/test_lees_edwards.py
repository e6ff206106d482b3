"""Lees-Edwards boundary: image shift and velocity jump; a dilute gas keeps the affine profile."""

import numpy as np
import pytest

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


@pytest.mark.slow
def test_dilute_gas_keeps_affine_profile():
    """Free grains drifting through the sheared edge over and over: the non-affine velocity
    u_x - gamma_dot y, read with the wrapped y, is what the unwrapped motion gives
    (u_x0 - gamma_dot (y0 + u_y t)): the velocity jump at each crossing is exactly the
    image's velocity, and grains at rest in the affine frame stay there."""
    rng = np.random.default_rng(5)
    lx = ly = 14.0
    n = 8      # mean free path about 50 d: most grains go through the edge without colliding
    x = np.stack([np.linspace(-6.1, 6.1, n), rng.uniform(-7, 7, n)], axis=1)  # apart
    rate = 0.2
    u = np.zeros((n, 2))
    u[:, 0] = rate * x[:, 1]
    u[2:, 1] = rng.choice([-1.0, 1.0], n - 2) * rng.uniform(15.0, 25.0, n - 2)
    e = make_engine(x, u, np.full(n, 0.5), (lx, ly), shear_rate=rate, restitution=0.9,
                    max_box=(14.0, 14.0))
    samples, crossings = [], 0
    y = e.x.to_numpy()[0][:, 1]
    for k in range(1, 41):
        e.advance(250)
        xs, us = e.x.to_numpy()[0], e.u.to_numpy()[0]
        unwrapped = u[:, 0] - rate * (x[:, 1] + u[:, 1] * k * 250 * e.dt)
        samples.append(us[:, 0] - rate * xs[:, 1] - unwrapped)
        crossings += int(np.sum(np.abs(xs[:, 1] - y) > ly / 2))   # came through the edge
        y = xs[:, 1]
    resid = np.abs(np.concatenate(samples))
    assert crossings > n              # the moving grains crossed the sheared edge often
    assert np.median(resid) < 1e-9    # every grain that has not collided
    assert float(e.offset[0]) != 0.0


def test_pair_across_sheared_edge_moves_as_in_the_bulk():
    """A pair touching through the image behaves as the same pair in the bulk while the
    image offset passes L_x/2 between neighbour builds (the stored pair images assume a
    continuous offset; wrapping it there used to drop such contacts)."""
    lx, ly, rate, gap, start = 4.0, 12.0, 1.0, 0.49, 1.98  # offset reaches lx/2 in ~4 steps
    edge = make_engine([[0.0, ly / 2 - gap], [0.1 - start, -ly / 2 + gap]],
                       [[rate * ly / 2, 0.0], [-rate * ly / 2, 0.0]], [1.0, 1.0], (lx, ly),
                       shear_rate=rate, restitution=0.5, friction=0.4, skin=1.0,
                       max_box=(12.0, 12.0), offset=start)
    bulk = make_engine([[0.0, gap], [0.1, -gap]], [[0.0, 0.0], [0.0, 0.0]], [1.0, 1.0],
                       (lx, ly), shear_rate=0.0, restitution=0.5, friction=0.4, skin=1.0,
                       max_box=(12.0, 12.0))
    touching_at_wrap = False
    for _ in range(200):
        before = float(edge.offset[0])
        edge.step()
        bulk.step()
        after = float(edge.offset[0])
        if before < lx / 2 <= after or after < before - lx / 2:  # passes lx/2 (or is wrapped)
            touching_at_wrap = bool(bulk.contacts.to_numpy()[0, 0])
        d_edge, _ = geometry.displacement(*edge.x.to_numpy()[0], lx, ly, float(edge.offset[0]))
        d_bulk = bulk.x.to_numpy()[0][0] - bulk.x.to_numpy()[0][1]
        assert np.linalg.norm(d_edge) == pytest.approx(np.linalg.norm(d_bulk), abs=1e-9)
        assert edge.contacts.to_numpy()[0].tolist() == bulk.contacts.to_numpy()[0].tolist()
    assert touching_at_wrap
