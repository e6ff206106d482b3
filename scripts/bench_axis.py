"""The turned body axis against the cosine and sine of every angle every step, in one process.

    python scripts/bench_axis.py [B] [A]       # default: B = 4 systems of 1000 grains, A = 1

The engine as it is (the axis turned by omega dt each step, docs/performance.md) and the same
engine with its force loop taking (cos theta, sin theta) and no turn, both prepared alike and
stepped in alternating rounds: the machine's drift cancels in the median of the round ratios.
"""

import inspect
import statistics
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from activegran import backend

ti = backend.init(threads=1)

import activegran.engine as em  # noqa: E402
import activegran.simulation as simmod  # noqa: E402
from activegran.bench import PREPARATION  # noqa: E402
from activegran.config import load  # noqa: E402
from activegran.forces import ForcePhase  # noqa: E402
from activegran.phases import Phases  # noqa: E402

ROUNDS, STEPS, N = 12, 400, 1000


def trig_engine():
    """Engine with the force loop and drift of before (the variant compared)."""
    finish = textwrap.dedent(inspect.getsource(ForcePhase._finish)).replace(
        "e = self.axis[b, i]",
        "e = ti.Vector([ti.cos(self.theta[b, i]), ti.sin(self.theta[b, i])])")
    drift = textwrap.dedent(inspect.getsource(Phases._drift)).replace(
        "if self.force_target[b] != 0.0:", "if False:")
    assert "ti.cos(self.theta" in finish and "if False:" in drift, "the engine changed"
    tmp = Path(tempfile.mkdtemp())
    (tmp / "trig_variant.py").write_text(
        "import taichi as ti\nfrom activegran.phases import turned\n" + finish + "\n" + drift)
    sys.path.insert(0, str(tmp))
    import trig_variant

    @ti.data_oriented
    class Trig(em.Engine):
        pass

    Trig._finish = trig_variant._finish
    Trig._drift = trig_variant._drift
    return Trig


def main():
    b = int(sys.argv[1]) if len(sys.argv) > 1 else 4
    activity = float(sys.argv[2]) if len(sys.argv) > 2 else 1.0
    sims = []
    for cls in (em.Engine, trig_engine()):
        simmod.Engine = cls
        cfg = load(overrides={"system.particles": N, "flow.inertial_number": 0.1,
                              "flow.activity": activity, **PREPARATION})
        s = simmod.Simulation([cfg.replace(system__seed=k + 1) for k in range(b)])
        s.prepare()
        s.start_shear()
        s.engine.advance(300)
        sims.append(s)
    times = ([], [])
    for _ in range(ROUNDS):
        for s, out in zip(sims, times):
            e = s.engine
            e.steps.to_numpy()
            t = time.perf_counter()
            e.advance(STEPS)
            e.steps.to_numpy()
            out.append((time.perf_counter() - t) / STEPS / (N * b) * 1e9)
    axis, trig = times
    ratio = statistics.median([c / a for a, c in zip(axis, trig)])
    print(f"A = {activity:g}, B = {b} x {N}: turned axis {statistics.median(axis):.1f} ns a "
          f"grain-step, cos/sin {statistics.median(trig):.1f}; speed-up {ratio:.3f}")


if __name__ == "__main__":
    main()
