"""The swim stress over a window against its closed form for free active disks that spin at
omega_0 and so move on circles (docs/model.md 6, "Swim stress over a window"), in numpy and
through the engine, and the orientation correlation time of such disks."""

import math

import numpy as np
import pytest

from activegran import swim
from activegran.operations import engine_view, push_swim
from tests.conftest import make_engine

M = math.pi / 4          # a unit disk's mass
FORCE, OMEGA = 0.5, 2.5
RADIUS = FORCE / (M * OMEGA**2)   # of the circle
AREA = 144.0


def circling(theta0, t, centre=(0.0, 0.0)):
    """Position, axis and velocity at times ``t`` of free disks (one per theta0) pushed by F e
    and spinning at omega_0, started at the circle's velocity: r = c - R e, v = R w0 e_perp."""
    th = np.add.outer(OMEGA * np.asarray(t), theta0)     # (T, N)
    e = np.stack([np.cos(th), np.sin(th)], axis=-1)
    r = np.asarray(centre) - RADIUS * e
    v = RADIUS * OMEGA * np.stack([np.sin(th), -np.cos(th)], axis=-1)
    return r, e, v


def closed_form(e_now, e_then):
    """(F R / S) sum_i [e_i(t) (x) e_i(t - w) - e_i(t) (x) e_i(t)] as xx, xy, yx, yy."""
    t = np.einsum("ia,ib->ab", e_now, e_then - e_now) * FORCE * RADIUS / AREA
    return t.reshape(4)


def feed(theta0, dt, samples, every, windows, shear_rate=0.0, centre=(0.0, 0.0)):
    t = np.arange(samples) * dt
    r, e, v = circling(theta0, t, centre)
    sw = swim.SwimWindows(windows, every)
    for k in range(samples):
        sw.push(t[k], shear_rate * t[k], r[k], e[k], v[k], shear_rate, FORCE, AREA,
                None if k == 0 else np.zeros(4))
    return sw, t, e


def test_windowed_swim_stress_of_circling_disks_is_the_closed_form():
    """sigma^w(t) = (F R / S) sum_i [e_i(t) (x) e_i(t - w) - e_i(t) (x) e_i(t)] at every record
    and window, for the lab-frame displacement exactly and for the time integral of the
    sampled velocities within the trapezoid rule's error; the first records hold only the
    windows that have begun."""
    theta0 = np.array([0.3, 2.0, 4.4])
    dt, every, windows = 0.008, 5, 6           # omega_0 dt = 0.02; windows 0.1 ... 0.6 in time
    sw, t, e = feed(theta0, dt, 200, every, windows)
    assert len(sw.records) == (200 - 1) // every
    for n, rec in enumerate(sw.records, start=1):
        now = n * every
        for k in range(1, windows + 1):
            lab, _, corr = rec["swim"][:, k - 1]
            if k > n:
                assert np.isnan(lab).all() and np.isnan(corr).all()
                continue
            want = closed_form(e[now], e[now - k * every])
            np.testing.assert_allclose(lab, want, rtol=1e-12, atol=1e-15)
            np.testing.assert_allclose(corr, want, rtol=0, atol=2e-4 * abs(want).max())
            assert rec["corr_e"][k - 1] == pytest.approx(math.cos(OMEGA * k * every * dt),
                                                         rel=1e-12)
    # a visible test: the windows' stresses differ and are not small
    assert abs(sw.records[-1]["swim"][0, -1]).max() > 0.1 * FORCE * RADIUS / AREA


def test_nonaffine_window_removes_the_shears_affine_displacement():
    """Under shear the free disks ignore the flow; the non-affine displacement is the lab one
    less gamma_dot e_x int_{t-w}^t y ds, with y = c_y - R sin(theta) integrated in closed form."""
    theta0 = np.array([0.7, 3.1])
    dt, every, windows, rate, cy = 0.004, 10, 4, 0.3, 1.7
    sw, t, e = feed(theta0, dt, 161, every, windows, shear_rate=rate, centre=(0.5, cy))
    rec = sw.records[-1]
    now = 160
    th = theta0 + OMEGA * t[now]
    for k in range(1, windows + 1):
        w = k * every * dt
        lab, nonaffine, _ = rec["swim"][:, k - 1]
        y_integral = cy * w + RADIUS / OMEGA * (np.cos(th) - np.cos(th - OMEGA * w))
        affine = np.zeros((len(theta0), 2))
        affine[:, 0] = rate * y_integral
        want = lab - swim.tensor(FORCE, AREA, e[now], affine)
        np.testing.assert_allclose(nonaffine, want, rtol=0, atol=1e-6 * abs(want).max())
        assert abs(nonaffine - lab).max() > 0.01 * abs(lab).max()


def test_summary_averages_to_the_turn_averaged_closed_form():
    """Over whole turns <sigma^w> = (F R / 2 S) N [[cos wt - 1, -sin wt], [sin wt, cos wt - 1]]
    (w t = omega_0 w): an isotropic part and an antisymmetric one; the readings add the
    contact + kinetic stress; tau_e is the first window where cos(omega_0 w) < 1/e."""
    theta0 = np.array([0.1, 1.3, 2.9, 4.0])
    n = len(theta0)
    dt, every, windows = 0.01, 4, 12            # records every 0.04, turns of 2.513
    samples = 1 + every * 628                     # 10 whole turns of records
    sw, t, e = feed(theta0, dt, samples, every, windows)
    pressure = 2.0
    out = swim.summary(sw.records, every * dt, every * dt, pressure)
    w = out["swim_windows_time"]
    np.testing.assert_allclose(w, np.arange(1, windows + 1) * every * dt)
    phase = OMEGA * w
    scale = FORCE * RADIUS * n / (2 * AREA * pressure)
    want = scale * np.stack([np.cos(phase) - 1, -np.sin(phase), np.sin(phase),
                             np.cos(phase) - 1], axis=1)
    np.testing.assert_allclose(out["swim_lab"], want, atol=2.5e-2 * scale)
    np.testing.assert_allclose(out["antisym_ckw_w"], -scale * np.sin(phase), atol=2.5e-2 * scale)
    np.testing.assert_allclose(out["mu_ckw_w"], scale * np.sin(phase), atol=2.5e-2 * scale)
    np.testing.assert_allclose(out["pressure_ckw_w"], want[:, 3], atol=2.5e-2 * scale)
    assert out["mu_ckw"] == out["mu_ckw_w"][-1]
    np.testing.assert_allclose(out["orientation_correlation"], np.cos(phase), atol=1e-9)
    tau = math.acos(math.exp(-1.0)) / OMEGA
    assert out["tau_e"] == pytest.approx(tau, abs=0.02 * every * dt * windows)


def test_windows_resume_from_their_state_bit_for_bit():
    theta0 = np.array([0.3, 2.0])
    t = np.arange(90) * 0.01
    r, e, v = circling(theta0, t)
    a = swim.SwimWindows(5, 3)
    for k in range(90):
        a.push(t[k], t[k], r[k], e[k], v[k], 0.1, FORCE, AREA, None if k == 0 else np.ones(4))
        if k == 40:
            b = swim.SwimWindows.from_state(a.state())
    for k in range(41, 90):
        b.push(t[k], t[k], r[k], e[k], v[k], 0.1, FORCE, AREA, np.ones(4))
    assert len(a.records) == len(b.records)
    for x, y in zip(a.records, b.records):
        assert x["swim"].tobytes() == y["swim"].tobytes()
        assert x["ck"].tobytes() == y["ck"].tobytes()


def test_the_engines_circling_disk_gives_the_closed_form():
    """A free disk in the engine, started at the circle's velocity, sampled as the Sampler
    does (unwrapped positions, axes from theta, lattice velocities): within the integrator's
    error of the closed form at every record and window."""
    theta0 = 0.3
    r0, _, v0 = circling(np.array([theta0]), np.array([0.0]), centre=(0.0, 0.0))
    e = make_engine(r0[0], v0[0], [1.0], (12.0, 12.0), force=FORCE, theta=[theta0],
                    omega=[OMEGA])
    e.start_clock(0)
    every, windows, steps = 4, 5, 160
    sw = swim.SwimWindows(windows, every)
    axes = []
    for k in range(41):
        if k:
            e.advance(steps)
        view = engine_view(e)
        th = view["theta"][0]
        axes.append(np.stack([np.cos(th), np.sin(th)], axis=-1))
        push_swim(sw, view, 0, None if k == 0 else np.zeros(4))
    assert float(view["clock"][1][0]) * OMEGA > 2 * math.pi      # more than a turn
    rec = sw.records[-1]
    for j in range(1, windows + 1):
        want = closed_form(axes[40], axes[40 - j * every])
        np.testing.assert_allclose(rec["swim"][0, j - 1], want, rtol=0,
                                   atol=1e-5 * abs(want).max())
        np.testing.assert_allclose(rec["swim"][2, j - 1], want, rtol=0,
                                   atol=5e-3 * abs(want).max())


def test_convergence_table_combines_the_seeds_window_by_window(tmp_path):
    """activegran.analysis.swim_windows: per activity, the seeds' per-window means averaged and
    their errors combined as independent; runs with other windows are refused."""
    from activegran.analysis import swim_windows

    runs = []
    for seed, theta0 in ((1, [0.2, 1.9]), (2, [0.9, 4.1])):
        sw, _, _ = feed(np.array(theta0), 0.01, 401, 4, 6)
        s = swim.summary(sw.records, 0.04, 0.04, 1.0)
        s.update(activity=0.5, inertial_number=0.01, seed=seed, mu_ck=0.1, mu_ck_err=0.01,
                 pressure_ck=1.0, pressure_ck_err=0.02)
        runs.append(s)
    text = swim_windows.markdown(runs, every=3)
    rows = [line for line in text.splitlines() if line.startswith("| 0.")]
    assert [r.split(" | ")[0] for r in rows] == ["| 0.12", "| 0.24"]    # windows 3 and 6
    last = rows[-1].split(" | ")
    mean = 0.5 * (runs[0]["mu_ckw_w"][-1] + runs[1]["mu_ckw_w"][-1])
    err = math.hypot(runs[0]["mu_ckw_w_err"][-1], runs[1]["mu_ckw_w_err"][-1]) / 2
    assert last[9] == f"{mean:.4f} ± {err:.4f}"
    assert last[2] == f"{-0.5 * (runs[0]['swim_lab'][-1, 1] + runs[1]['swim_lab'][-1, 1]):.4f}" \
        f" ± {math.hypot(runs[0]['swim_lab_err'][-1, 1], runs[1]['swim_lab_err'][-1, 1]) / 2:.4f}"
    assert "seeds 1, 2" in text and "mu_ck = 0.1000 ± 0.0071" in text
    swim_windows.figure(runs, tmp_path / "w.png")
    assert (tmp_path / "w.png").stat().st_size > 1000
    other = dict(runs[1], swim_windows=runs[1]["swim_windows"][:3])
    with pytest.raises(ValueError, match="different swim windows"):
        swim_windows.markdown([runs[0], other])


def test_a_run_shorter_than_the_longest_window_reports_the_longest_it_reached():
    sw, _, _ = feed(np.array([0.3, 1.1]), 0.01, 4 * 4 + 1, 4, 6)     # 4 records, 6 windows
    out = swim.summary(sw.records, 0.04, 0.04, 1.0)
    assert np.isnan(out["mu_ckw_w"][4:]).all() and np.isfinite(out["mu_ckw_w"][:4]).all()
    assert out["swim_window_longest"] == pytest.approx(0.16)
    assert out["mu_ckw"] == out["mu_ckw_w"][3] and np.isfinite(out["pressure_ckwn"])
    text = swim.text(dict(out, tau_e_strain=float("nan")))
    assert "over a strain of 0.16" in text[0] and "beyond the longest window (0.24)" in text[1]


def test_the_summary_reads_the_first_window_of_five_correlation_times():
    """tau_e resolved (omega_0 tau_e = arccos(1/e), 0.477 here): the scalars are those of the
    first window of at least 5 tau_e, not the longest, whose noise is the largest."""
    sw, _, _ = feed(np.array([0.3, 1.1, 2.5]), 0.01, 1 + 10 * 60, 10, 30)   # windows 0.1 ... 3
    out = swim.summary(sw.records, 0.1, 0.1, 1.0)
    assert out["tau_e"] == pytest.approx(math.acos(math.exp(-1)) / OMEGA, abs=0.01)
    assert out["swim_window_used"] == pytest.approx(2.4)
    assert out["mu_ckw"] == out["mu_ckw_w"][23] and out["swim_window_longest"] == 3.0
