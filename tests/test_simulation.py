"""Whole runs: barostat, batching, the CLI and the run file (docs/model.md 4, 6)."""

import json

import numpy as np
import pytest

from activegran import config, io
from activegran.analysis.report import MAY_BE_UNDETERMINED
from activegran.cli import main
from activegran.simulation import SUMMARY_KEYS, Simulation

SMALL = {"system.particles": 64, "preparation.duration": 8.0, "run.observable_interval": 0.01}


def small(**over):
    d = dict(SMALL)
    d.update(over)
    return config.load(overrides=d)


@pytest.mark.slow
def test_barostat_holds_pressure_and_is_stable():
    """sigma_yy -> P within 2 % (time average) at I = 0.01 and 0.3; at A = 1 the contact
    stress held at P, or with barostat.stress = total the contact + kinetic stress (then the
    contact part is below P by the kinetic part); sheared passive grains resist: mu > 0."""
    active = {"flow.inertial_number": 0.1, "flow.activity": 1.0, "run.strain": 3.0,
              "run.transient_strain": 1.0}
    cfgs = [
        small(**{"flow.inertial_number": 0.01, "run.strain": 0.6, "run.transient_strain": 0.2}),
        small(**{"flow.inertial_number": 0.3, "run.strain": 15.0, "run.transient_strain": 3.0}),
        small(**active),
        small(**active, **{"barostat.stress": "total"}),
    ]
    sim = Simulation(cfgs)
    out = sim.run()
    assert out[0]["sigma_yy"] == pytest.approx(1.0, abs=0.02)
    assert out[1]["sigma_yy"] == pytest.approx(1.0, abs=0.02)
    assert out[0]["mu"] > 0.1 and out[1]["mu"] > 0.2     # tau = -sigma_xy > 0 resists
    contact, total = out[2], out[3]
    assert contact["sigma_yy"] == pytest.approx(1.0, abs=0.02)
    assert total["sigma_yy"] + total["kinetic_yy"] == pytest.approx(1.0, abs=0.02)
    assert total["kinetic_yy"] > 0.02 and total["sigma_yy"] < contact["sigma_yy"] - 0.015


@pytest.mark.slow
def test_batch_equals_single_runs_and_does_not_leak():
    a = small(**{"run.strain": 0.3, "run.transient_strain": 0.1, "preparation.duration": 2.0})
    b = a.replace(flow__inertial_number=0.05, flow__activity=0.5, system__seed=7)
    batch = Simulation([a, b, a])
    batch.run()
    singles = []
    for cfg in (a, b):
        s = Simulation(cfg)
        s.run()
        singles.append(s)
    for k, single in ((0, singles[0]), (1, singles[1]), (2, singles[0])):
        for name in ("x", "u", "theta", "omega"):
            np.testing.assert_array_equal(getattr(batch.engine, name).to_numpy()[k],
                                          getattr(single.engine, name).to_numpy()[0])


def test_cli_run_writes_complete_file(tmp_path, capsys):
    out = tmp_path / "tiny.h5"
    rc = main(["run", "-N", "40", "--strain", "0.4", "--transient", "0.1", "-I", "0.1",
               "--set", "preparation.duration=2", "--set", "run.frame_interval=0.2",
               "--set", "run.swim_window_spacing=0.05", "--set", "run.swim_windows=3",
               "-q", "-o", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "mu" in text and "phi" in text and "noise floor" in text
    assert "swim stress" not in text and "gamma_dot tau_e" in text   # passive: no swim line
    summary = io.read_summary(out)
    for key in SUMMARY_KEYS:
        assert key in summary, key
        if key in MAY_BE_UNDETERMINED:   # NaN only with its reason
            assert np.isfinite(summary[key]) or summary[f"{key}_note"].startswith("undetermined")
        else:
            assert np.isfinite(summary[key]), key
    for key in ("axis_ex", "angle_ev"):
        assert f"{key} " in text or "undetermined" in text
    for key in ("mu_err", "phi_err", "coordination_err", "delta_z_err"):
        assert key in summary
    with io.open_run(out) as f:
        assert f.attrs["status"] == "complete"
        assert f["particles/grains/position/value"].shape[1:] == (40, 2)
        assert f["particles/grains/position/value"].shape[0] >= 3
        assert f["particles/grains/box/edges/value"].shape[1:] == (2, 2)
        assert "kymograph" in f["observables"]
        cfg_text = f["parameters/config"][()].decode()
    assert config.from_dict(__import__("tomllib").loads(cfg_text)).system.particles == 40
    frame = io.read_frame(out, -1)
    assert frame.n == 40 and frame.box.lx > 0
    # the verdicts and their figures (docs/model.md 6, "Steady and homogeneous")
    assert "verdicts: stationary = " in text and "homogeneous = " in text
    for key in ("stationary", "homogeneous", "banded_share", "mu_tau", "gas_fraction",
                "polarisation", "delta_sigma_diff", "delta_sigma_p_ck"):
        assert key in summary, key
    assert not summary["stationary"]          # still in its transient: mu grows from 0
    assert "mu drifts" in summary["stationary_note"]
    obs = io.read_observables(out)
    bins = obs["phi_profile"][1].shape[1]
    assert obs["phi_profile"][1].shape == (len(obs["mu"][1]), bins) and bins >= 1
    assert np.all(obs["phi_profile"][1] >= 0) and np.all(np.isfinite(obs["banded"][1]))
    from activegran.analysis.selection import run_summary
    again = run_summary(out)                   # the summary recomputed from the file's samples
    for key in ("mu", "mu_err", "phi", "delta_z", "stationary", "homogeneous", "axis_ex_raw",
                "mu_ckw", "delta_sigma_p_ckwn_err", "swim_records"):
        assert again[key] == summary[key], key
    np.testing.assert_array_equal(again["swim_lab"], summary["swim_lab"])
    # a shorter run records the longer one's samples up to its strain (and one more at its
    # end, off the sample grid): run_summary(upto) of the longer is the shorter's summary
    short = tmp_path / "short.h5"
    assert main(["run", "-N", "40", "--strain", "0.3", "--transient", "0.1", "-I", "0.1",
                 "--set", "preparation.duration=2", "--set", "run.frame_interval=0.2",
                 "--set", "run.swim_window_spacing=0.05", "--set", "run.swim_windows=3",
                 "-q", "-o", str(short)]) == 0
    capsys.readouterr()
    mine, theirs = io.read_observables(out), io.read_observables(short)
    n = len(theirs["mu"][1]) - 1
    assert theirs["strain"][1][n - 1] <= 0.3 < theirs["strain"][1][n]
    np.testing.assert_array_equal(mine["mu"][1][:n], theirs["mu"][1][:n])
    upto = run_summary(out, upto=0.3)
    assert "steps" not in upto and upto["strain_averaged"] < summary["strain_averaged"] - 0.05
    shorter = run_summary(short, upto=float(theirs["strain"][1][n - 1]))
    for key in ("mu", "mu_err", "phi", "delta_z", "stationary", "homogeneous", "axis_ex_raw",
                "mu_ckw", "delta_sigma_p_ckwn_err", "swim_records", "strain_averaged"):
        assert upto[key] == shorter[key], key
    assert main(["info", str(out)]) == 0
    info = capsys.readouterr().out
    assert "complete" in info and "stationary = false" in info
    assert main(["render", str(out), "--profile-kymograph", str(tmp_path / "p.png"), "-q"]) == 0
    assert (tmp_path / "p.png").stat().st_size > 1000


@pytest.mark.parametrize("args, word", [
    (["run", "-N", "1"], "system.particles"),
    (["run", "-I", "0"], "flow.inertial_number"),
    (["run", "-I", "2"], "flow.inertial_number"),
    (["run", "-A", "-1"], "flow.activity"),
    (["run", "--set", "contact.friction=-1"], "contact.friction"),
    (["run", "--set", "contact.restitution=0"], "contact.restitution"),
    (["run", "--set", "contact.restitution=1.5"], "contact.restitution"),
    (["run", "--set", "nope.key=1"], "nope.key"),
    (["run", "--set", "flow.bogus=1"], "flow.bogus"),
    (["run", "--set", "system.particles=abc"], "system.particles"),
])
def test_bad_input_is_one_line_exit_2(args, word, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert word in err and len(err.splitlines()) == 1


def test_config_round_trip_and_file_errors(tmp_path):
    cfg = config.load(overrides=["flow.activity=0.4", "run.strain=7"])
    p = tmp_path / "c.toml"
    p.write_text(cfg.to_toml())
    assert config.load(p) == cfg
    p.write_text("[flow\n")
    with pytest.raises(config.ConfigError, match="not valid TOML"):
        config.load(p)
    with pytest.raises(config.ConfigError, match="does not exist"):
        config.load(tmp_path / "missing.toml")


def test_cli_sweep_dry_run_lists_points(tmp_path, capsys):
    assert main(["sweep", "scripts/sweeps/quick.toml", str(tmp_path / "q"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "28 points (0 done)" in out


@pytest.mark.slow
def test_cli_bench_prints_json_lines(capsys):
    assert main(["bench", "--sizes", "40", "--batches", "2", "--batch-n", "40", "--steps", "10",
                 "--threads", "0", "--workers", "2"]) == 0   # threads 0: no restart of Taichi here
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()
            if line.startswith("{")]
    assert [(r["particles"], r["systems"], r["workers"]) for r in rows] == [
        (40, 1, 1), (40, 2, 1), (40, 2, 2)]
    assert all(r["particle_steps_per_s"] > 0 and r["steps"] == 10 for r in rows)
    # two concurrent single-threaded processes: the row is their sum
    assert len(rows[2]["per_worker"]) == 2 and rows[2]["threads"] == 1
    assert rows[2]["particle_steps_per_s"] == pytest.approx(sum(rows[2]["per_worker"]), rel=1e-6)


def test_activity_switched_on_mid_run_pushes_along_the_present_axes():
    """A passive system's angles turn with the spins but its axes are not turned (they are
    not read); switching the activity on (the live demo's slider) sets them from the angles,
    and the force then follows them. Red when set_flow leaves the axes of the shear onset."""
    sim = Simulation(small(**{"flow.activity": 0.0, "flow.inertial_number": 0.1,
                              "preparation.duration": 2.0}))
    sim.prepare()
    sim.start_shear()
    e = sim.engine
    e.advance(600)
    theta = e.theta.to_numpy()[0]
    stale = e.axis.to_numpy()[0]
    now = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    assert np.abs(stale - now).max() > 1e-4        # the passive run turned the grains
    sim.set_flow(0, activity=1.0)
    np.testing.assert_allclose(e.axis.to_numpy()[0], now, rtol=0, atol=1e-14)
    e.advance(1)
    th = e.theta.to_numpy()[0]
    np.testing.assert_allclose(e.axis.to_numpy()[0], np.stack([np.cos(th), np.sin(th)], 1),
                               rtol=0, atol=1e-12)


def test_a_reused_engine_gives_the_bits_of_a_new_one():
    """activegran.pool: a Simulation of the shape of one that is gone gets that one's Engine,
    renewed (every field as a new Engine has it, the contact law and time step its own), and
    runs bit for bit as on a new Engine, after the engine ran another system of that shape
    (another activity, friction and time step)."""
    import gc

    from activegran import pool

    cfg = small(**{"flow.activity": 0.5, "run.strain": 0.2, "run.transient_strain": 0.05,
                   "preparation.duration": 2.0})
    other = cfg.replace(flow__activity=1.0, contact__friction=0.1, run__time_step_fraction=0.03)
    first = Simulation(other)
    first.run()
    used = first.engine
    del first
    gc.collect()
    again = Simulation(cfg)
    fresh = Simulation(cfg)                         # the other is lent: a new Engine
    assert again.engine is used and fresh.engine is not used   # the pool lent it again ...
    new, renewed = fresh.engine.snapshot(), used.snapshot()    # ... renewed: as a new one
    for key, value in new.items():
        np.testing.assert_array_equal(value, renewed[key], err_msg=key)
    a, b = again.run(), fresh.run()
    assert a[0]["mu"] == b[0]["mu"] and a[0]["phi"] == b[0]["phi"]
    for name in ("x", "u", "omega", "theta"):
        np.testing.assert_array_equal(getattr(again.engine, name).to_numpy(),
                                      getattr(fresh.engine, name).to_numpy(), err_msg=name)
    assert pool.shape(1, 64, used.params) != pool.shape(2, 64, used.params)


def test_system_aspect_sets_the_cell_and_the_compression_keeps_it():
    """system.aspect = L_x / L_y of the initial cell at the same area (1: the square of
    before, bit for bit); the isotropic compression keeps it; two aspects in one batch."""
    from activegran.preparation import initial_state

    square = initial_state(small())
    for aspect in (0.5, 2.0):
        st = initial_state(small(**{"system.aspect": aspect}))
        lx, ly = st["box"]
        assert lx / ly == pytest.approx(aspect, rel=1e-12)
        assert lx * ly == pytest.approx(square["box"][0] * square["box"][1], rel=1e-12)
        assert np.all(np.abs(st["x"][:, 0]) <= lx / 2) and np.all(np.abs(st["x"][:, 1]) <= ly / 2)
    assert square["box"][0] == square["box"][1]
    cfgs = [small(**{"system.aspect": a, "preparation.duration": 4.0, "run.strain": 0.1,
                     "run.transient_strain": 0.02}) for a in (0.5, 2.0)]
    sim = Simulation(cfgs)
    prepared = sim.prepare()
    lx, ly = sim.engine.lx.to_numpy(), sim.engine.ly.to_numpy()
    np.testing.assert_allclose(lx / ly, [0.5, 2.0], rtol=1e-9)
    assert np.all(prepared["area_fraction"] > 0.6)
    out = sim.run()
    assert all(np.isfinite(s["mu"]) and s["phi"] > 0.5 for s in out)


def test_constant_volume_at_a_chosen_area_fraction():
    """barostat.enabled = false with barostat.area_fraction: the prepared packing is rescaled
    affinely to that area fraction at the shear's start (aspect kept) and the box stays; below
    and above the prepared one, in one batch; without enabled = false it is refused."""
    over = {"preparation.duration": 4.0, "run.strain": 0.1, "run.transient_strain": 0.02,
            "barostat.enabled": False, "flow.inertial_number": 0.05, "flow.activity": 0.5}
    cfgs = [small(**over, **{"barostat.area_fraction": phi}) for phi in (0.60, 0.80)]
    sim = Simulation(cfgs)
    prepared = sim.prepare()["area_fraction"]
    assert np.all((prepared > 0.60) & (prepared < 0.80))
    before = sim.engine.lx.to_numpy() / sim.engine.ly.to_numpy()
    x0 = sim.engine.x.to_numpy()
    sim.start_shear()
    e = sim.engine
    lx, ly = e.lx.to_numpy(), e.ly.to_numpy()
    phi = e.area_grains.to_numpy() / (lx * ly)
    np.testing.assert_allclose(phi, [0.60, 0.80], rtol=1e-12)
    np.testing.assert_allclose(lx / ly, before, rtol=1e-12)
    assert np.abs(e.x.to_numpy() - x0).max() > 0.1          # moved with the cell
    assert np.all(np.isfinite(e.x.to_numpy()))
    out = sim.run()
    np.testing.assert_allclose([s["phi"] for s in out], [0.60, 0.80], rtol=1e-12)
    assert out[1]["sigma_yy"] > out[0]["sigma_yy"]        # denser: a larger pressure
    np.testing.assert_array_equal(sim.engine.lx.to_numpy(), lx)
    with pytest.raises(config.ConfigError, match="needs barostat.enabled = false"):
        small(**{"barostat.area_fraction": 0.8})


def test_each_sample_sums_its_own_interval():
    """The running sums restart at every sample: a constant area fraction reads the same in
    every sample however long the run has summed: sums as if 1e11 steps had been taken into
    the shear (a sum that large rounds each step's 0.6 to its last place, 1.5e-5) must not
    show."""
    over = {"preparation.duration": 2.0, "run.strain": 0.06, "run.transient_strain": 0.0,
            "run.observable_interval": 0.01, "barostat.enabled": False,
            "barostat.area_fraction": 0.6, "flow.inertial_number": 0.05,
            "flow.activity": 0.5}
    sim = Simulation([small(**over)])
    sim.prepare()
    sim.start_shear()               # (which restarts every sum)
    e = sim.engine
    e.acc.from_numpy(e.acc.to_numpy() + 1e11 * e.instant())
    e.acc_steps.from_numpy(e.acc_steps.to_numpy() + 10**11)
    out = sim.run()
    phi = [s["phi"] for s in sim.tracks[0].samples]
    assert len(phi) >= 5
    np.testing.assert_allclose(phi, 0.6, rtol=1e-13)
    assert out[0]["phi"] == pytest.approx(0.6, rel=1e-13)


def test_the_homogeneity_sample_weights_velocities_with_the_body_masses():
    """A sphere run's profile of the non-affine velocity is mass-weighted with m ~ d^3 (its
    grains' masses), not with a disk's d^2: the last sample (at the run's end) is what
    homogeneity.measure gives for the final state with the sphere masses."""
    from activegran import homogeneity, units

    cfg = small(**{"system.body": "sphere", "run.strain": 0.03,
                   "run.transient_strain": 0.0, "flow.inertial_number": 0.1,
                   "flow.activity": 0.5})
    sim = Simulation([cfg])
    sim.run()
    fr = sim.frame(0)
    args = (fr.position, fr.diameter, fr.box, fr.velocity, fr.theta, fr.delta_z,
            float(sim.engine.shear_rate[0]), sim.tracks[0].profile_bins)
    spheres = homogeneity.measure(*args, mass=units.grain_mass_inertia(fr.diameter,
                                                                       body="sphere")[0])
    disks = homogeneity.measure(*args)
    got = sim.tracks[0].samples[-1]["velocity_deviation"]
    assert got == pytest.approx(spheres["velocity_deviation"], rel=1e-12)
    assert abs(disks["velocity_deviation"] / got - 1) > 1e-3
