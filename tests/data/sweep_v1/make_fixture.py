"""How ``directory.tar.xz`` was made: run with activegran at commit a0d77a5 (before point ids
named the physics, MODEL_VERSION), as ``python make_fixture.py sweep.toml OUT`` and then
``tar -C OUT --sort=name --owner=0 --group=0 --numeric-owner -cJf directory.tar.xz .``.

The sweep's two groups run in this process, one after the other (I = 0.2 first, the
costliest), with a checkpoint at every sample; the process SIGKILLs itself at the fourth
checkpoint of the I = 0.4 shear: what a killed sweep leaves (``index.csv`` with the first
point, its complete run file, the second point's ``.h5.part`` with status running, its group
checkpoint and the free lock files).  Packed: the run files (4 MB each, mostly empty
chunks) compress to a few tens of kB.  tests/test_sweep.py resumes it with today's code.
"""
import os
import signal
import sys
from pathlib import Path

import activegran.sweep.runner as runner
import activegran.sweep.worker as worker
from activegran import sweep
from activegran.simulation import Simulation

src, out = Path(sys.argv[1]), Path(sys.argv[2])


class InProcess:
    name = "local"

    def run(self, fn, tasks):
        for k, args in enumerate(tasks):
            yield k, fn(*args), None


worker.CHECKPOINT_EVERY = 0.0          # a checkpoint at every sample
runner._make_executor = lambda *a: InProcess()
KILL_AT = int(os.environ.get("KILL_AT", "4"))
saved = {"n": 0}
original = Simulation.save_checkpoint


def save(self, path):
    original(self, path)
    if self.configs[0].flow.inertial_number == 0.4 and self.started:
        saved["n"] += 1
        if saved["n"] >= KILL_AT:
            os.kill(os.getpid(), signal.SIGKILL)   # as a killed sweep: no cleanup at all


Simulation.save_checkpoint = save
s = sweep.load(src)
opts = sweep.resolve_options(s.options, workers=1)
sweep.run(s, out, options=opts, progress=False, log=print)
print("NOT KILLED")
