"""The box geometry's numpy functions and their kernel twins agree point by point on random
sheared boxes, bit for bit where the kernels cannot fuse operations (one definition written
twice: the same nearest-integer rule, floor(t + 1/2), on both sides), and the control rules'
twins agree with what the engine does in a step."""

import math

import numpy as np
import pytest
import taichi as ti

from activegran import control, geometry
from activegran.engine import Q
from tests.conftest import make_engine

M = 4000
G = geometry.taichi_funcs()


@ti.kernel
def _kernel_twins(ri: ti.types.ndarray(), rj: ti.types.ndarray(), box: ti.types.ndarray(),
                  img: ti.types.ndarray(), out: ti.types.ndarray()):
    for p in range(ri.shape[0]):
        a = ti.Vector([ri[p, 0], ri[p, 1]])
        c = ti.Vector([rj[p, 0], rj[p, 1]])
        lx, ly, off = box[p, 0], box[p, 1], box[p, 2]
        dr, k = G.displacement(a, c, lx, ly, off)
        di = G.image_displacement(a, c, img[p, 0], img[p, 1], lx, ly, off)
        w, kw = G.wrap(a, lx, ly, off)
        for q, v in ti.static(enumerate((dr[0], dr[1], k, di[0], di[1], w[0], w[1], kw,
                                         G.wrap_offset(off, lx)))):
            out[p, q] = v


def test_numpy_and_kernel_twins_agree_bitwise_on_sheared_boxes():
    rng = np.random.default_rng(11)
    box = np.stack([rng.uniform(2, 40, M), rng.uniform(2, 40, M), np.zeros(M)], axis=1)
    box[:, 2] = rng.uniform(-3, 3, M) * box[:, 0]              # offsets of several L_x
    ri = rng.uniform(-1.5, 1.5, (M, 2)) * box[:, :2]           # points out of the cell too
    rj = rng.uniform(-0.5, 0.5, (M, 2)) * box[:, :2]
    rj[:50] = ri[:50] - 0.5 * box[:50, :2]                      # exactly half a box apart
    img = rng.integers(-2, 3, (M, 2)).astype(float)
    out = np.zeros((M, 9))
    _kernel_twins(ri, rj, box, img, out)
    lx, ly, off = box[:, 0], box[:, 1], box[:, 2]
    dr, k = geometry.displacement(ri, rj, lx, ly, off)
    di = geometry.image_displacement(ri, rj, img[:, 0], img[:, 1], lx, ly, off)
    w, _ = geometry.wrap(ri, None, lx, ly, off, 0.0)
    kw = np.floor((ri[:, 1] + 0.5 * ly) / ly)
    np.testing.assert_array_equal(out[:, 0:2], dr)
    np.testing.assert_array_equal(out[:, 2], k)
    # IEEE arithmetic in the kernels (no fast math): the same bits as numpy
    np.testing.assert_array_equal(out[:, 3:5], di)
    np.testing.assert_array_equal(out[:, 5:7], w)
    np.testing.assert_array_equal(out[:, 7], kw)
    np.testing.assert_array_equal(out[:, 8], geometry.wrap_offset(off, lx))
    # the minimum image is the nearest: |dx| <= L_x/2, |dy| <= L_y/2, and the displacement
    # is the image displacement through the row k it picked
    assert np.all(np.abs(dr[:, 1]) <= ly / 2 + 1e-12) and np.all(np.abs(dr[:, 0]) <= lx / 2 + 1e-12)
    m = np.round((ri[:, 0] - rj[:, 0] - k * off - dr[:, 0]) / lx)
    np.testing.assert_allclose(geometry.image_displacement(ri, rj, k, m, lx, ly, off), dr,
                               atol=1e-9)


def test_control_twins_are_what_the_engine_does():
    """One step of a free grain with barostat, locostat and a ramped force: the engine's box,
    velocity and force against the numpy twins of the rules."""
    e = make_engine([[0.0, 0.0], [3.0, 3.0]], [[0.3, -0.2], [0.1, 0.4]], [1.0, 1.0],
                    (12.0, 12.0), shear_rate=0.5, theta=[0.4, 1.0])
    e.set_system(0, baro_coef=2.0, loco_time=5e-3, force_target=0.7, force_now=0.0,
                 ramp_strain=0.25)
    inst = e.instant()[0]
    vcm = inst[[Q.velocity_cm_x, Q.velocity_cm_y]]
    ly, u0 = float(e.ly[0]), e.u.to_numpy()[0]
    e.step()
    dt = e.dt
    assert float(e.ly[0]) == pytest.approx(ly * control.box_scale_np(2.0, inst[Q.sigma_yy], 1.0, dt),
                                           rel=1e-15)
    c = control.relaxed_share_np(dt, 5e-3)
    assert c == pytest.approx(1 - math.exp(-dt / 5e-3), rel=1e-15)
    f = control.active_amplitude_np(0.7, float(e.strain[0]), 0.25)
    assert float(e.force_now[0]) == f and 0 < f < 0.7
    m = np.pi / 4
    kick = 0.5 * dt * f * np.array([[math.cos(0.4), math.sin(0.4)], [math.cos(1.0), math.sin(1.0)]]) / m
    np.testing.assert_allclose(e.u.to_numpy()[0], u0 - c * vcm + kick, rtol=1e-12)
    assert control.active_amplitude_np(0.7, 1.0, 0.25) == 0.7
    assert control.active_amplitude_np(0.7, 0.1, 0.0) == 0.7
