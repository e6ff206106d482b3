"""Two-body checks of the contact law against theory (docs/model.md 3)."""

import numpy as np
import pytest

from activegran import units
from tests.conftest import make_engine, tol

BOX = (10.0, 10.0)


# dt = t_c/1000: the contact law is checked where the time discretisation error
# (first order in dt, and dependent on where in a step the contact begins) is below 1 %.
FINE = 0.001 * np.pi * np.sqrt((np.pi / 8) / 1e4)


def collide(restitution, damping_ratio, v=0.5, dt=FINE):
    x = [[-0.52, 0.0], [0.52, 0.0]]
    u = [[v, 0.0], [-v, 0.0]]
    e = make_engine(x, u, [1.0, 1.0], BOX, restitution=restitution, damping_ratio=damping_ratio,
                    dt=dt)
    # until the pair has separated: 0.04 of approach plus a long contact
    for _ in range(int(0.2 / dt)):
        e.step()
    return e


@pytest.mark.parametrize("restitution", [0.1, 0.5, 0.9])
def test_head_on_restitution_equals_e(restitution):
    """calibration 'exact': the clipped dashpot restitutes e (within 1 %)."""
    v = 0.5
    e = collide(restitution, units.exact_damping_ratio(restitution), v=v)
    u = e.u.to_numpy()[0]
    measured = (u[1, 0] - u[0, 0]) / (2 * v)
    assert measured == pytest.approx(restitution, rel=0.01)
    # and no contact left, momentum conserved exactly
    assert e.contacts.to_numpy().sum() == 0
    assert abs(u[:, 0].sum()) < tol(1e-12, 1e-6)


@pytest.mark.slow
def test_a_collision_far_from_the_origin_restitutes_as_at_it():
    """Positions stay float64 whatever the precision: a head-on collision 9000 d from the
    centre of a long box (where a float32 position resolves only 5e-4 d, a tenth of the
    largest overlap) restitutes as the same collision at the centre."""
    b = units.exact_damping_ratio(0.5)
    far = 9000.0
    out = []
    for x0 in (0.0, far):
        e = make_engine([[x0 - 0.52, 0.0], [x0 + 0.52, 0.0]], [[0.5, 0.0], [-0.5, 0.0]],
                        [1.0, 1.0], (2.5 * far, 10.0), restitution=0.5, damping_ratio=b,
                        dt=10 * FINE, max_box=(2.5 * far, 12.0))
        for _ in range(int(0.02 / FINE)):
            e.step()
        u = e.u.to_numpy()[0]
        out.append((u[1, 0] - u[0, 0]) / 1.0)
    assert out[0] == pytest.approx(0.5, rel=0.02)
    assert out[1] == pytest.approx(out[0], rel=tol(1e-6, 1e-4))


def test_standard_calibration_matches_clipped_theory():
    b = units.standard_damping_ratio(0.1)
    e = collide(0.1, b)
    u = e.u.to_numpy()[0]
    assert (u[1, 0] - u[0, 0]) / 1.0 == pytest.approx(units.clipped_restitution(b), rel=0.01)


def angular_momentum(e):
    x, u = e.x.to_numpy()[0], e.u.to_numpy()[0]
    m, inertia, w = e.mass.to_numpy()[0], e.inertia.to_numpy()[0], e.omega.to_numpy()[0]
    return float(np.sum(m * (x[:, 0] * u[:, 1] - x[:, 1] * u[:, 0])) + np.sum(inertia * w))


def test_oblique_collision_conserves_angular_momentum():
    x = [[-0.6, 0.0], [0.6, 0.45]]
    u = [[0.5, 0.1], [-0.5, 0.0]]
    e = make_engine(x, u, [1.0, 0.9], BOX, restitution=0.3, friction=0.4, omega=[2.0, -1.0])
    before = angular_momentum(e)
    spun = False
    for _ in range(3000):
        e.step()
        spun |= bool(e.contacts.to_numpy().sum())
    assert spun
    after = angular_momentum(e)
    assert after == pytest.approx(before, rel=tol(1e-9, 1e-5), abs=1e-12)
    # friction must have changed the spins
    assert not np.allclose(e.omega.to_numpy()[0], [2.0, -1.0])


def test_sliding_contact_obeys_coulomb():
    """Pressed disks sliding past each other: |f_t| = mu_p f_n and the contact counts as sliding."""
    x = [[-0.49, 0.0], [0.49, 0.0]]
    u = [[0.3, 5.0], [-0.3, -5.0]]
    e = make_engine(x, u, [1.0, 1.0], BOX, restitution=0.5, friction=0.4)
    for _ in range(12):
        e.step()
    f = e.force.to_numpy()[0, 0]
    xr = e.x.to_numpy()[0]
    n = (xr[0] - xr[1]) / np.linalg.norm(xr[0] - xr[1])
    t = np.array([-n[1], n[0]])
    fn, ft = f @ n, f @ t
    assert fn > 0
    assert abs(ft) == pytest.approx(0.4 * fn, rel=tol(1e-9, 1e-5))
    assert e.sliding.to_numpy()[0].tolist() == [1, 1]


def test_sticking_history_survives_rebuild():
    x = [[-0.495, 0.0], [0.495, 0.0]]
    u = [[0.2, 0.01], [-0.2, -0.01]]
    e = make_engine(x, u, [1.0, 1.0], BOX, restitution=0.5, friction=0.4)
    for _ in range(10):
        e.step()
    assert e.sliding.to_numpy().sum() == 0 and e.contacts.to_numpy().sum() == 2
    xi_before = e.neighbours.xi.to_numpy()[0, :, 0].copy()
    f_before = e.force.to_numpy()[0].copy()
    assert np.all(np.abs(xi_before) > 0)
    rebuilds = int(e.neighbours.rebuilds[0])
    e.refresh()  # forced neighbour rebuild, no motion
    assert int(e.neighbours.rebuilds[0]) == rebuilds + 1
    np.testing.assert_array_equal(e.neighbours.xi.to_numpy()[0, :, 0], xi_before)
    # tangential force unchanged (the normal part changes by the damping velocity used)
    xr = e.x.to_numpy()[0]
    n = (xr[0] - xr[1]) / np.linalg.norm(xr[0] - xr[1])
    t = np.array([-n[1], n[0]])
    assert e.force.to_numpy()[0][0] @ t == pytest.approx(f_before[0] @ t, rel=tol(1e-12, 1e-5))
    # both sides hold the same history
    assert xi_before[0] == xi_before[1]
