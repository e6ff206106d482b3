"""Homogeneity observables on constructed states (docs/model.md 6, "Steady and homogeneous")."""

import numpy as np
import pytest

from activegran import homogeneity as h
from activegran.frame import Box

LX = LY = 30.0


def lattice(rows=30, cols=30, lx=LX, ly=LY):
    """Unit disks on a square lattice filling the cell (area fraction pi/4)."""
    i, j = np.meshgrid(np.arange(cols), np.arange(rows))
    pos = np.stack([-0.5 * lx + (i.ravel() + 0.5) * lx / cols,
                    -0.5 * ly + (j.ravel() + 0.5) * ly / rows], axis=1)
    return pos, np.ones(len(pos))


def measure(pos, d, box, velocity=None, theta=None, rate=0.1, bins=15):
    if velocity is None:
        velocity = np.zeros_like(pos)
        velocity[:, 0] = rate * pos[:, 1]
    theta = np.zeros(len(pos)) if theta is None else theta
    return h.measure(pos, d, box, velocity, theta, np.zeros(len(pos)), rate, bins)


def test_a_uniform_packing_is_homogeneous():
    pos, d = lattice()
    m = measure(pos, d, Box(LX, LY, 4.3))
    np.testing.assert_allclose(m["phi_profile"], np.pi / 4, rtol=1e-12)
    assert m["gas_fraction"] == 0 and m["void_area"] == 0 and m["banded"] == 0
    assert m["phi_local_spread"] < 1e-12
    assert m["velocity_deviation"] < 1e-12   # the affine profile itself


def test_a_slab_with_a_gap_across_the_cell_is_banded_with_the_gap_fraction():
    pos, d = lattice()
    keep = pos[:, 1] < 3.0     # a dense slab y < 3, a gap of 12 of the height 30 above it
    m = measure(pos[keep], d[keep], Box(LX, LY, 0.0))
    assert m["banded"] == 1 and m["void_span"] == 1
    assert m["gas_fraction"] == pytest.approx(12 / 30, abs=1 / 10)   # grid rows of 3 d
    assert m["void_area"] == pytest.approx(m["gas_fraction"])        # one void
    gap = np.isclose(m["phi_profile"], 0)
    assert gap.sum() / len(gap) == pytest.approx(12 / 30, abs=1 / 15)
    assert np.all(m["phi_profile"][~gap] > 0.3)


def test_a_gap_across_the_sheared_edge_is_one_void():
    pos, d = lattice()
    keep = np.abs(pos[:, 1]) < 9.0   # dense in the middle, gas above y = 9 and below -9
    for offset in (0.0, 7.3, -11.1):
        m = measure(pos[keep], d[keep], Box(LX, LY, offset))
        assert m["banded"] == 1
        # the two halves of the gap meet through the Lees-Edwards image: one void
        assert m["void_area"] == pytest.approx(m["gas_fraction"]) and m["gas_fraction"] > 0.3


def test_a_bubble_through_the_sheared_edge_joins_its_image_and_is_not_a_band():
    """A bubble straddling the top edge at x = a appears at the bottom at x = a - offset (the
    image above is displaced by +offset): one void, and not a band."""
    pos, d = lattice()
    offset = 9.0
    top = (pos[:, 1] > 12) & (np.abs(pos[:, 0] - 3.0) < 3.0)
    bottom = (pos[:, 1] < -12) & (np.abs(pos[:, 0] - (3.0 - offset)) < 3.0)
    keep = ~(top | bottom)
    m = measure(pos[keep], d[keep], Box(LX, LY, offset))
    assert m["banded"] == 0 and m["void_span"] < 0.5
    assert m["gas_fraction"] > 0 and m["void_area"] == pytest.approx(m["gas_fraction"])
    # the same bubbles with the bottom half where the opposite shift would put it: two voids
    bottom = (pos[:, 1] < -12) & (np.abs(pos[:, 0] - (3.0 + offset)) < 3.0)
    keep = ~(top | bottom)
    m = measure(pos[keep], d[keep], Box(LX, LY, offset))
    assert m["void_area"] == pytest.approx(m["gas_fraction"] / 2)


def test_a_bubble_inside_the_cell_is_gas_but_not_a_band():
    pos, d = lattice()
    keep = np.hypot(pos[:, 0], pos[:, 1]) > 6.0
    m = measure(pos[keep], d[keep], Box(LX, LY, 0.0))
    assert 0 < m["gas_fraction"] < 0.2 and m["banded"] == 0
    assert m["void_span"] < 0.5


def test_the_velocity_profile_deviation():
    pos, d = lattice()
    rate, box = 0.1, Box(LX, LY, 0.0)
    uniform = np.zeros_like(pos)
    uniform[:, 0] = rate * pos[:, 1] + 0.7     # affine plus a uniform drift (v_cm): no deviation
    assert measure(pos, d, box, velocity=uniform, rate=rate)["velocity_deviation"] < 1e-12
    plug = np.zeros_like(pos)
    plug[:, 0] = rate * LY * 0.25 * np.sign(pos[:, 1])   # two plugs, all shear at y = 0
    m = measure(pos, d, box, velocity=plug, rate=rate)
    assert m["velocity_deviation"] > 0.1
    # each layer's mean non-affine velocity
    centres = -0.5 * LY + (np.arange(15) + 0.5) * LY / 15
    np.testing.assert_allclose(m["velocity_profile"],
                               rate * LY * 0.25 * np.sign(centres) - rate * centres, atol=1e-12)


def test_the_polarisation_of_all_grains_and_of_the_dense_cells():
    pos, d = lattice()
    keep = pos[:, 1] < 3.0
    pos, d = pos[keep], d[keep]
    theta = np.where(pos[:, 1] > 0.0, 0.0, np.pi)   # opposite halves of the slab
    theta[pos[:, 1] < -14] = 0.5 * np.pi
    m = measure(pos, d, Box(LX, LY, 0.0), theta=theta)
    e = np.stack([np.cos(theta), np.sin(theta)], 1).mean(0)
    assert m["polarisation"] == pytest.approx(np.linalg.norm(e))
    aligned = measure(pos, d, Box(LX, LY, 0.0), theta=np.full(len(pos), 1.0))
    assert aligned["polarisation"] == pytest.approx(1.0)
    assert aligned["polarisation_dense"] == pytest.approx(1.0)


def test_the_profile_and_grid_follow_the_box():
    assert h.profile_bins(Box(30.0, 31.0)) == 16
    assert h.grid_shape(Box(30.0, 31.0)) == (10, 10)
    assert h.profile_bins(Box(30.0, 0.5)) == 1


def test_a_bubble_across_the_periodic_x_edge_is_one_void():
    pos, d = lattice()
    keep = np.hypot(np.abs(pos[:, 0]) - 0.5 * LX, pos[:, 1]) > 6.0   # centred on x = +-L_x/2
    m = measure(pos[keep], d[keep], Box(LX, LY, 0.0))
    assert m["gas_fraction"] > 0 and m["void_area"] == pytest.approx(m["gas_fraction"])


def test_a_slit_across_most_of_the_width_is_not_a_band():
    pos, d = lattice()
    slit = (np.abs(pos[:, 1]) < 4.5) & (np.abs(pos[:, 0]) < 0.35 * LX)   # 70 % of the width
    m = measure(pos[~slit], d[~slit], Box(LX, LY, 0.0))
    assert 0.5 < m["void_span"] < 1 and m["banded"] == 0
    wide = np.abs(pos[:, 1]) < 4.5                                      # all of it
    assert measure(pos[~wide], d[~wide], Box(LX, LY, 0.0))["banded"] == 1


def test_a_state_that_is_not_finite_gives_nan_not_an_error():
    pos, d = lattice()
    bins = h.profile_bins(Box(LX, float("nan")))
    assert bins == 1
    m = measure(pos, d, Box(LX, float("inf")), bins=bins)
    assert all(np.isnan(m[k]).all() for k in (*h.PROFILES, *h.SCALARS))
    pos[3, 0] = np.nan
    assert np.isnan(measure(pos, d, Box(LX, LY))["gas_fraction"])


def test_a_grid_that_is_all_gas_is_one_void_across_the_cell():
    """No dense cell at all: one void of the whole area, spanning the width, banded."""
    labels, count = h.voids(np.ones((3, 4), bool), 1.3, 12.0)
    assert count == 1 and np.all(labels == 1)
    area, span = h.void_sizes(labels, count)
    assert area.tolist() == [1.0] and span.tolist() == [1.0]
    pos = np.array([[0.0, 0.0]])
    m = measure(pos, np.array([0.1]), Box(LX, LY, 2.0))
    assert m["gas_fraction"] == 1.0 and m["banded"] == 1.0 and m["void_area"] == 1.0
    # one dense cell: still one void
    g = np.ones((3, 4), bool)
    g[1, 1] = False
    labels, count = h.voids(g, 0.0, 12.0)
    assert count == 1 and labels[1, 1] == 0 and (labels == 1).sum() == 11
