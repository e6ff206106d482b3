"""Stress, Z, zeta and delta_Z on a hand-built configuration equal hand-computed values (docs/model.md 6)."""

import numpy as np
import pytest

from activegran import observables
from tests.conftest import make_engine

K = 1e4


def test_three_disks_hand_computed():
    # A - B - C in a row; A-B overlap 0.01 with A sliding (mu_p = 0, tangential motion),
    # B-C overlap 0.02, static.  No damping (e = 1), so f_n = k_n delta exactly.
    x = [[-0.995, 0.0], [0.0, 0.0], [0.98, 0.0]]
    u = [[0.0, 0.3], [0.0, 0.0], [0.0, 0.0]]
    lx, ly = 8.0, 6.0
    e = make_engine(x, u, [1.0, 1.0, 1.0], (lx, ly), restitution=1.0, friction=0.0)
    # refresh evaluates forces without a tangential increment: one step flags the slide
    e.step()
    e.compute_totals()
    inst = dict(zip(__import__("activegran.engine", fromlist=["INSTANT"]).INSTANT,
                    e.instant()[0]))
    xs = e.x.to_numpy()[0]
    d_ab = np.linalg.norm(xs[1] - xs[0])
    d_bc = np.linalg.norm(xs[2] - xs[1])
    f_ab, f_bc = K * (1.0 - d_ab), K * (1.0 - d_bc)
    area = lx * ly
    # sigma_yy, sigma_xx: each contact counted from both sides, 1/(2S) sum f r (docs/model.md 6)
    sxx = (2 * f_ab * d_ab * ((xs[1, 0] - xs[0, 0]) / d_ab) ** 2
           + 2 * f_bc * d_bc * ((xs[2, 0] - xs[1, 0]) / d_bc) ** 2) / (2 * area)
    assert inst["sigma_xx"] == pytest.approx(sxx, rel=1e-3)
    assert abs(inst["sigma_yy"]) < 1e-3 * sxx
    assert e.contacts.to_numpy()[0].tolist() == [1, 2, 1]
    assert e.sliding.to_numpy()[0].tolist() == [1, 1, 0]
    assert inst["coordination"] == pytest.approx(4 / 3)
    zeta = 2 / 4
    assert inst["sliding_per_grain"] / inst["coordination"] == pytest.approx(zeta)
    np.testing.assert_allclose(e.delta_z.to_numpy()[0], [3.0, 1.5, 2.0])
    assert inst["area_fraction"] == pytest.approx(3 * np.pi / 4 / area)
    # what a sample (and so the summary) reports for this state, against the hand values:
    # Z = 4/3, zeta = 2/4, delta_Z = 3 + 1/2 - 4/3 = 13/6; delta_sigma = sigma_xx/P - 1
    values = observables.from_means(e.instant()[0], pressure=2.0)
    assert values["coordination"] == pytest.approx(4 / 3)
    assert values["sliding_fraction"] == pytest.approx(0.5)
    assert values["delta_z"] == pytest.approx(13 / 6)
    assert values["delta_sigma"] == pytest.approx(sxx / 2.0 - 1.0, rel=1e-3)
    assert values["phi"] == pytest.approx(3 * np.pi / 4 / area)


def test_friction_is_the_shear_stress_resisting_the_flow():
    """mu = tau/P with tau = -sigma_xy: a pair sheared past each other (i above j moving
    right, so the flow is gamma_dot > 0) pulls i back and j forward, and that is mu > 0."""
    e = make_engine([[0.0, 0.49], [0.0, -0.49]], [[0.5, 0.0], [-0.5, 0.0]], [1.0, 1.0],
                    (8.0, 8.0), restitution=1.0, friction=0.4)
    e.step()
    f_top = e.force.to_numpy()[0, 0]
    assert f_top[0] < 0   # the grain above is held back by the one below
    values = observables.from_means(e.instant()[0], pressure=1.0)
    assert values["mu"] > 0
    # sigma_xy = (1/2S) sum_i sum_j f_ij^x r_ij^y, here 2 f_x (top) * r^y / (2 S)
    x = e.x.to_numpy()[0]
    assert -values["mu"] == pytest.approx(f_top[0] * (x[0, 1] - x[1, 1]) / 64.0, rel=1e-9)


def test_the_orientation_histograms_are_their_numpy_twins():
    """Engine.observe's two histograms against observables.orientation_histograms_np: axes of
    every angle (several turns, negative ones), the non-affine velocities less v_cm."""
    rng = np.random.default_rng(2)
    n, rate, bins = 30, 0.7, 36
    g = np.stack(np.meshgrid(np.arange(6), np.arange(5)), axis=-1).reshape(-1, 2)
    x = (g + 0.5) * [2.0, 2.0] - [6.0, 5.0] + rng.uniform(-0.1, 0.1, (n, 2))
    u = rng.normal(0, 1, (n, 2))
    theta = rng.uniform(-20, 20, n)
    e = make_engine(x, u, np.full(n, 0.9), (12.0, 10.0), shear_rate=rate, theta=theta)
    e.observe()
    inst = e.instant()[0]
    vcm = inst[[observables.INSTANT.index("velocity_cm_x"), observables.INSTANT.index("velocity_cm_y")]]
    v = u - vcm
    v[:, 0] -= rate * x[:, 1]
    axes = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    hx, hv = observables.orientation_histograms_np(theta, axes, v, bins)
    np.testing.assert_array_equal(e.hist_x.to_numpy()[0], hx)
    np.testing.assert_array_equal(e.hist_v.to_numpy()[0], hv)
    assert hx.sum() == n and hv.sum() == n and np.count_nonzero(hx) > 10
