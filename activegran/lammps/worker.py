"""The activegran side of the comparison with LAMMPS (``scripts/compare_lammps.py``): a
worker process that prepares a packing, exports it for LAMMPS and either times sheared steps
or shears and summarises the steady state in the quantities both codes report.

    python -m activegran.lammps.worker SPEC_JSON   # prints WORKER_TAG + the JSON result
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from activegran.lammps import VIRIAL_PARTS, CompareError
from activegran.observables import active_virial_np as active_snapshot
from activegran.observables import amplitude_errors

WORKER_TAG = "COMPARE_LAMMPS_RESULT "

# keys of activegran's steady-state summary that both codes report
SUMMARY_KEYS = ("mu", "phi", "coordination", "sliding_fraction", "delta_z", "delta_sigma", "sigma_yy",
                "sigma_xx")
ORIENTATION_KEYS = ("axis_ex", "amp_ex", "angle_ev", "amp_ev")


def worker(spec: dict) -> dict:
    """Runs in its own process (one Taichi thread pool): prepare, export the packing, then
    either time ``Engine.advance`` (``bench``) or shear and summarise (``physics``)."""
    from activegran import config
    from activegran.bench import launched
    from activegran.simulation import Simulation

    over = dict(spec["overrides"])
    if spec["mode"] == "bench":
        from activegran.bench import PREPARATION

        over.update(PREPARATION)   # the quick preparation of activegran bench
    else:
        over.update({"run.strain": spec["strain"], "run.transient_strain": spec["transient"]})
    cfg = config.load(overrides=over)
    b = int(spec.get("batches", 1))
    t0 = time.perf_counter()
    sim = Simulation([cfg.replace(system__seed=cfg.system.seed + k) for k in range(b)],
                     threads=spec["threads"] or None)
    setup_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    prep = sim.prepare()
    prepare_s = time.perf_counter() - t0
    e = sim.engine
    if spec.get("packing"):
        fr = sim.frame(0)
        np.savez(spec["packing"], x=fr.position, u=fr.velocity, omega=e.omega.to_numpy()[0],
                 theta=e.theta.to_numpy()[0],
                 diameter=fr.diameter, box=np.array([fr.box.lx, fr.box.ly, fr.box.offset]),
                 phi=float(prep["area_fraction"][0]), z=float(prep["coordination"][0]),
                 p=float(prep["pressure"][0]))
    out = dict(mode=spec["mode"], threads=spec["threads"], batches=b, particles=cfg.system.particles,
               setup_s=round(setup_s, 3), prepare_s=round(prepare_s, 3), time_step=sim.dt,
               preparation=dict(phi=float(prep["area_fraction"][0]), z=float(prep["coordination"][0]),
                                p=float(prep["pressure"][0])))
    if spec["mode"] == "bench":
        sim.start_shear()
        e.advance(spec["warmup"])
        e.steps.to_numpy()  # sync
        steps = spec["steps"]
        if spec.get("go"):   # concurrent workers: say ready, then start together
            Path(spec["go"] + f".ready{spec['worker']}").touch()
            while not Path(spec["go"]).exists():
                time.sleep(0.001)
        forms0 = launched(e)
        t0 = time.perf_counter()
        e.advance(steps)
        e.steps.to_numpy()
        wall = time.perf_counter() - t0
        out.update(steps=steps, seconds=round(wall, 4), parallel=e.parallel,
                   forms={f: n - forms0[f] for f, n in launched(e).items()},
                   particle_steps_per_s=cfg.system.particles * b * steps / wall)
        return out
    p = cfg.flow.pressure
    snaps = []   # per sample: the active virial of the configuration (active_snapshot)

    def snapshot(s, _step):
        while len(snaps) < len(s.tracks[0].samples):
            snaps.append(activegran_snapshot(s))

    summary = sim.run(callback=snapshot)[0]
    from activegran import observables, stats

    track = sim.tracks[0]
    keep = [k for k, s in enumerate(track.samples) if s["strain"] >= cfg.run.transient_strain]
    kept = [track.samples[k] for k in keep]
    blocks = cfg.run.error_blocks
    mu_yx, mu_yx_err = stats.block_average([-s["sigma_yx"] / p for s in kept], blocks)
    keys = SUMMARY_KEYS + tuple(f"{q}_{r}" for r in observables.READINGS
                                for q in ("pressure", "mu", "delta_sigma"))
    for key in keys:
        out[key], out[key + "_err"] = float(summary[key]), float(summary[key + "_err"])
    for key in ("sigma_yy", "sigma_xx"):   # in units of P, as the LAMMPS side
        out[key], out[key + "_err"] = out[key] / p, out[key + "_err"] / p
    for key, value in summary.items():
        if key.startswith(ORIENTATION_KEYS):
            out[key] = value if isinstance(value, str) else float(value)
    bins = cfg.engine.histogram_bins
    out.update(amplitude_errors(np.array([track.hist_x[k] for k in keep]).reshape(-1, bins),
                                np.array([track.hist_v[k] for k in keep]).reshape(-1, bins), blocks))
    # the active and swim virial from the readings of the step means (ca - c, cs - c), and what
    # the sample-step snapshots give for the rest (yx, the origin part, the axes, the centre)
    series = {}
    for name, r in (("active", "ca"), ("swim", "cs")):
        series[f"{name}_xy"] = [s["mu"] - s[f"mu_{r}"] for s in kept]
        series[f"{name}_yy"] = [s[f"pressure_{r}"] - s["sigma_yy"] / p for s in kept]
        series[f"{name}_xx"] = [s[f"delta_sigma_{r}"] + s[f"pressure_{r}"] - s["sigma_xx"] / p
                                for s in kept]
    for key in VIRIAL_PARTS:
        if key not in series:
            scale = 1.0 if key.startswith(("sum_", "com_")) else 1.0 / p
            series[key] = [snaps[k][key] * scale for k in keep if k < len(snaps)]
    for key, values in series.items():
        out[key], out[key + "_err"] = stats.block_average(values, blocks)
    out.update(mu_yx=mu_yx, mu_yx_err=mu_yx_err, steps=int(summary["steps"]), samples=len(kept),
               strain_averaged=float(summary["strain_averaged"]), seconds=round(sim.wall_time, 3),
               particle_steps_per_s=cfg.system.particles * summary["steps"] / sim.wall_time)
    return out


def activegran_snapshot(sim) -> dict:
    """:func:`active_snapshot` of system 0 of a Simulation (its unwrapped positions, axes,
    positions at the shear start, present active force)."""
    e = sim.engine
    th = e.theta.to_numpy()[0]
    area = float(e.lx.to_numpy()[0] * e.ly.to_numpy()[0])
    return active_snapshot(np.column_stack([np.cos(th), np.sin(th)]), e.unwrapped_positions()[0],
                           e.x_start.to_numpy()[0], e.mass.to_numpy()[0],
                           float(e.force_now.to_numpy()[0]), area)


def _start_worker(spec: dict) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "activegran.lammps.worker", json.dumps(spec)]
    env = dict(os.environ)
    env.pop("ACTIVEGRAN_THREADS", None)  # the thread count is passed explicitly
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _worker_result(proc: subprocess.Popen, spec: dict, log, t0: float) -> dict:
    out, err = proc.communicate()
    log.write(out + err)
    for line in out.splitlines()[::-1]:
        if line.startswith(WORKER_TAG):
            res = json.loads(line[len(WORKER_TAG):])
            res["wall_process_s"] = round(time.perf_counter() - t0, 2)
            return res
    tail = (err or out).strip().splitlines()[-1:] or ["no output"]
    raise CompareError(f"activegran worker ({spec['mode']}, {spec['threads']} threads) failed: {tail[0]}")


def run_worker(spec: dict, log) -> dict:
    """A subprocess running :func:`worker`; returns its JSON result."""
    t0 = time.perf_counter()
    return _worker_result(_start_worker(spec), spec, log, t0)


def run_concurrent(spec: dict, workers: int, workdir: Path, log) -> list[dict]:
    """``workers`` single-threaded subprocesses at once (what a sweep's local executor runs),
    their timed windows started together (each waits for the file ``go``)."""
    go = workdir / f"go-{os.getpid()}-{time.monotonic_ns()}"
    t0 = time.perf_counter()
    specs = [dict(spec, threads=1, go=str(go), worker=k, packing="") for k in range(workers)]
    procs = [_start_worker(s) for s in specs]
    try:
        while not all(Path(f"{go}.ready{k}").exists() for k in range(workers)):
            if any(p.poll() is not None for p in procs):
                break   # one failed before its timing: reported below
            time.sleep(0.01)
        go.touch()
        return [_worker_result(p, s, log, t0) for p, s in zip(procs, specs)]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        for f in [go] + [Path(f"{go}.ready{k}") for k in range(workers)]:
            f.unlink(missing_ok=True)


def result_line(result: dict) -> str:
    """What a worker process prints last: the tag and its JSON result."""
    return WORKER_TAG + json.dumps(result)


if __name__ == "__main__":
    print(result_line(worker(json.loads(sys.argv[1]))), flush=True)
