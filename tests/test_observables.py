"""Stress, Z, zeta and delta_Z on a hand-built configuration equal hand-computed values (SPEC 6)."""

import numpy as np
import pytest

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
    # sigma_yy, sigma_xx: each contact counted from both sides, 1/(2S) sum f r (SPEC 6)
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
    assert 3 + zeta - 4 / 3 == pytest.approx(3 + inst["sliding_per_grain"] / inst["coordination"]
                                            - inst["coordination"])
    assert inst["area_fraction"] == pytest.approx(3 * np.pi / 4 / area)
