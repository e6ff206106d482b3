"""Writes tests/data/checkpoint_v1.ckpt: a checkpoint of format 1 (today's at the time), one
system of 40 grains stopped a third of the way through its shear, with no run file (so that it
resumes anywhere).  tests/test_checkpoint.py resumes it; it is not rewritten when the format
changes: it is the older checkpoint a newer activegran must still resume.

    python tests/data/make_checkpoint_fixture.py
"""

from pathlib import Path

from activegran import config
from activegran.errors import Interrupted
from activegran.simulation import Simulation

HERE = Path(__file__).parent
OVERRIDES = {"system.particles": 40, "preparation.duration": 2.0, "run.strain": 0.3,
             "run.transient_strain": 0.05, "flow.activity": 0.5, "run.observable_interval": 0.01}


def main():
    path = HERE / "checkpoint_v1.ckpt"
    sim = Simulation(config.load(overrides=OVERRIDES))
    total = sim.make_tracks()[0].total_steps

    def stop(s, step):
        if step >= total // 3:
            s.save_checkpoint(path)
            raise Interrupted("fixture written")

    try:
        sim.run(outputs=[None], checkpoint=path, checkpoint_every=1e9, callback=stop)
    except Interrupted:
        pass
    print(f"wrote {path} ({path.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
