"""Same seed, 1 and 2 CPU threads, threads sharing out whole systems or the grains of every
system: bit-identical trajectories (no order-dependent float sums)."""

import os
import subprocess
import sys

import numpy as np
import pytest

SCRIPT = """
import sys, numpy as np
from activegran import config
from activegran.simulation import Simulation
for mode in sys.argv[2:]:   # the modes of one thread count share a process (one Taichi start)
    cfg = config.load(overrides={"system.particles": 64, "preparation.duration": 2.0,
                                 "run.strain": 0.2, "run.transient_strain": 0.05,
                                 "flow.activity": 0.5, "engine.parallel": mode})
    sim = Simulation([cfg, cfg.replace(system__seed=2)])
    sim.run()
    e = sim.engine
    assert e.parallel == mode
    np.savez(f"{sys.argv[1]}{mode}.npz", x=e.x.to_numpy(), u=e.u.to_numpy(), w=e.omega.to_numpy(),
             xi=e.xi.to_numpy(), inst=e.inst.to_numpy())
"""


def test_one_and_two_threads_and_both_parallel_modes_agree_bitwise(tmp_path):
    out = {}
    for threads, modes in ((1, ("systems",)), (2, ("systems", "grains"))):
        stem = tmp_path / f"t{threads}"
        env = dict(os.environ, ACTIVEGRAN_THREADS=str(threads))
        subprocess.run([sys.executable, "-c", SCRIPT, str(stem), *modes], check=True, env=env,
                       capture_output=True, timeout=600)
        for mode in modes:
            out[threads, mode] = np.load(f"{stem}{mode}.npz")
    ref = out[1, "systems"]
    for case in ((2, "systems"), (2, "grains")):
        for key in ("x", "u", "w", "xi", "inst"):
            np.testing.assert_array_equal(ref[key], out[case][key], err_msg=f"{key} {case}")


def test_auto_parallel_mode_follows_the_cost_model():
    from activegran.engine import choose_parallel

    cpu = dict(arch="cpu", threads=2)
    assert choose_parallel("auto", 8, 1000, **cpu) == "systems"      # a batch: whole systems
    assert choose_parallel("auto", 3, 1000, **cpu) == "systems"      # 2 rounds of 2 beat grains
    assert choose_parallel("auto", 1, 1000, **cpu) == "systems"      # one thread beats the hand-off
    assert choose_parallel("auto", 1, 100_000, **cpu) == "grains"    # big system: both threads
    assert choose_parallel("auto", 1, 100_000, arch="cpu", threads=1) == "systems"
    assert choose_parallel("auto", 128, 1000, arch="cuda") == "grains"
    assert choose_parallel("grains", 8, 1000, **cpu) == "grains"     # asked for: as asked
    with pytest.raises(ValueError, match="engine.parallel"):
        choose_parallel("threads", 8, 1000, **cpu)
