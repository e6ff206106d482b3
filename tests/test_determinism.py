"""Same seed, 1 and 2 CPU threads: bit-identical trajectories (no order-dependent float sums)."""

import os
import subprocess
import sys

import numpy as np

SCRIPT = """
import sys, numpy as np
from activegran import config
from activegran.simulation import Simulation
cfg = config.load(overrides={"system.particles": 64, "preparation.duration": 2.0,
                             "run.strain": 0.2, "run.transient_strain": 0.05,
                             "flow.activity": 0.5})
sim = Simulation([cfg, cfg.replace(system__seed=2)])
sim.run()
e = sim.engine
np.savez(sys.argv[1], x=e.x.to_numpy(), u=e.u.to_numpy(), w=e.omega.to_numpy(),
         xi=e.xi.to_numpy(), inst=e.inst.to_numpy())
"""


def test_one_and_two_threads_agree_bitwise(tmp_path):
    out = {}
    for threads in (1, 2):
        path = tmp_path / f"t{threads}.npz"
        env = dict(os.environ, ACTIVEGRAN_THREADS=str(threads))
        subprocess.run([sys.executable, "-c", SCRIPT, str(path)], check=True, env=env,
                       capture_output=True, timeout=600)
        out[threads] = np.load(path)
    for key in ("x", "u", "w", "xi", "inst"):
        np.testing.assert_array_equal(out[1][key], out[2][key], err_msg=key)
