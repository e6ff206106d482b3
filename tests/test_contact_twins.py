"""The contact law's parts (normal spring and clipped dashpot, tangential spring with history,
Coulomb's limit) and the whole pair force: each ``ti.func`` and its numpy twin agree bit for bit
on random contacts, sticking and sliding, approaching and separating (float64: the twins are
numpy float64)."""

import numpy as np
import pytest
import taichi as ti

from activegran import contact
from tests.conftest import PRECISION

pytestmark = pytest.mark.skipif(PRECISION != "float64", reason="the twins are float64")
M = 3000


@ti.kernel
def _kernel_law(law_values: ti.types.ndarray(), share: ti.f64, pairs: ti.types.ndarray(),
                out: ti.types.ndarray()):
    law = contact.law_from(law_values)
    for p in range(pairs.shape[0]):
        q = ti.Vector([pairs[p, k] for k in ti.static(range(14))])
        dr = ti.Vector([q[0], q[1]])
        du = ti.Vector([q[4], q[5]])
        dp = ti.Vector([q[6], q[7]])
        f, moment_i, moment_j, xi, sliding, overlap = contact.pair_force(
            law, share, dr, q[2], q[3], du, dp, q[8], q[9], q[10], q[11], q[12], q[13])
        fn = contact.normal_force(law, 0.02 * q[2], 3.0 * q[4], q[10])
        ft, xs = contact.tangential_spring(law, q[12], q[5], q[13])
        fc, xc, sc = contact.coulomb(law, ft, xs, fn)
        for k, v in ti.static(enumerate((f[0], f[1], moment_i, moment_j, xi, sliding, overlap,
                                         fn, ft, xs, fc, xc, sc))):
            out[p, k] = v


def random_contacts(rng, n):
    """Touching pairs of unit-ish disks: overlaps up to 5 %, rates of either sign, histories
    from none to past Coulomb's limit, a tenth evaluated only (dt = 0)."""
    ri, rj = rng.uniform(0.4, 0.6, n), rng.uniform(0.4, 0.6, n)
    angle = rng.uniform(0, 2 * np.pi, n)
    dist = (ri + rj) * (1 - rng.uniform(1e-6, 0.05, n))
    dr = np.stack([dist * np.cos(angle), dist * np.sin(angle)], axis=1)
    du, dp = rng.normal(0, 1, (n, 2)), rng.normal(0, 1, (n, 2))
    wi, wj = rng.normal(0, 3, n), rng.normal(0, 3, n)
    mi, mj = np.pi * ri**2, np.pi * rj**2
    xi = rng.normal(0, 1e-3, n) * rng.choice([0.0, 1.0, 30.0], n)
    dt = np.where(rng.uniform(size=n) < 0.1, 0.0, 6e-4)
    return np.column_stack([dr, ri, rj, du, dp, wi, wj, mi, mj, xi, dt])


@pytest.mark.parametrize("share", [1.0, 0.0])
def test_the_law_and_its_parts_agree_with_their_numpy_twins_bit_for_bit(share):
    rng = np.random.default_rng(5)
    values = np.array(contact.law_values(1e4, 5e3, 0.4, 0.23), dtype=float)
    pairs = random_contacts(rng, M)
    out = np.zeros((M, 13))
    _kernel_law(values, share, pairs, out)
    law = contact.law_np(values)
    q = pairs.T
    f, mi, mj, xi, sliding, overlap = contact.pair_force_np(
        law, share, pairs[:, 0:2], q[2], q[3], pairs[:, 4:6], pairs[:, 6:8], q[8], q[9], q[10],
        q[11], q[12], q[13])
    for k, want in enumerate((f[:, 0], f[:, 1], mi, mj, xi, sliding, overlap)):
        np.testing.assert_array_equal(out[:, k], want, err_msg=f"pair_force output {k}")
    fn = contact.normal_force_np(law, 0.02 * q[2], 3.0 * q[4], q[10])
    ft, xs = contact.tangential_spring_np(law, q[12], q[5], q[13])
    fc, xc, sc = contact.coulomb_np(law, ft, xs, fn)
    for k, want in enumerate((fn, ft, xs, fc, xc, sc), start=7):
        np.testing.assert_array_equal(out[:, k], want, err_msg=f"part output {k}")
    # the draw covers the branches: clipped and pushing normal forces, sticking and sliding
    assert 0.05 < np.mean(fn == 0) < 0.95 and 0.05 < np.mean(sliding) < 0.95
    assert np.all(np.abs(fc) <= 0.4 * fn * (1 + 1e-12))


def test_the_parts_follow_the_documented_law():
    """f_n = max(k_n delta - gamma_n v_n, 0), gamma_n = 2 b sqrt(k_n m); xi + v_t dt; at the
    limit the history is rescaled to |k_t xi| = mu_p f_n, its sign kept."""
    law = contact.law_np(contact.law_values(1e4, 5e3, 0.4, 0.25))
    fn = contact.normal_force_np(law, np.array([0.01, 0.01]), np.array([-1.0, 50.0]), 1.0)
    np.testing.assert_allclose(fn, [1e4 * 0.01 + 2 * 0.25 * 100.0, 0.0])
    ft, xi = contact.tangential_spring_np(law, 1e-4, 0.5, 2e-4)
    assert xi == pytest.approx(2e-4) and ft == pytest.approx(-5e3 * 2e-4)
    fc, xc, sc = contact.coulomb_np(law, np.array([-5.0, 0.1]), np.array([1e-3, -2e-5]),
                                    np.array([10.0, 10.0]))
    np.testing.assert_allclose(fc, [-4.0, 0.1])
    np.testing.assert_allclose(xc, [4.0 / 5e3, -2e-5])
    assert list(sc) == [1, 0]
