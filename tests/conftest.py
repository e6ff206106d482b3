"""Shared set-up: Taichi starts once per session; small hand-built engines for physics tests;
the slow tests run only with ``--run-slow`` (what ``.ci/run`` does)."""

import os

import numpy as np
import pytest

os.environ.setdefault("TI_LOG_LEVEL", "warn")
# kernels compiled without Taichi's own IR passes: ~3x faster to compile (most of a cold
# run of the suite), the same numbers (tests/test_determinism.py checks both ways bitwise);
# inherited by the processes the tests start
os.environ.setdefault("ACTIVEGRAN_QUICK_COMPILE", "1")

from activegran import backend  # noqa: E402

# the engine's precision for this session: float64, or float32 where tests/test_precision.py
# runs the two-body, conservation and checkpoint tests again in a process of its own
PRECISION = os.environ.get("ACTIVEGRAN_TEST_PRECISION", "float64")
backend.init(arch="cpu", precision=PRECISION)


def tol(float64, float32):
    """A tolerance of a check of the engine's numbers: the first in float64, the second (set
    by the rounding of float32 numbers) in float32."""
    return float32 if PRECISION == "float32" else float64

from activegran.engine import MODE_SHEAR, EngineParameters, load  # noqa: E402
from activegran.units import standard_damping_ratio  # noqa: E402

# Engines by shape (activegran.pool): Taichi compiles an engine's kernels for its own fields,
# so every new Engine costs seconds of compilation (most of a cold-cache test run); the
# engines make_engine lends a test go back when it ends, for the next test of that shape.
_LENT: list = []


@pytest.fixture(autouse=True)
def _return_engines():
    yield
    from activegran import pool

    while _LENT:
        pool.give_back(_LENT.pop())


def pooled_engine(systems, n, params):
    """An Engine of this shape as if new (activegran.pool.lend), lent until the test ends."""
    from activegran import pool

    e = pool.lend(systems, n, params)
    _LENT.append(e)
    return e


def give_back(e):
    """Return a pooled engine before the test ends (a hypothesis test's examples, one after
    the other, then share one engine)."""
    from activegran import pool

    _LENT[:] = [x for x in _LENT if x is not e]
    pool.give_back(e)


def make_engine(x, u, diameter, box, *, shear_rate=0.0, stiffness=1e4, restitution=1.0,
                friction=0.0, stiffness_ratio=0.5, damping_ratio=None, dt=None, omega=None,
                theta=None, force=0.0, skin=0.3, systems=1, max_box=(12.0, 12.0), capacity=32,
                offset=0.0, pressure=1.0, lever_arm="contact_point"):
    """An Engine holding one hand-built system (copied into every system slot)."""
    x = np.asarray(x, float)
    n = len(x)
    diameter = np.asarray(diameter, float)
    mass = np.pi * diameter**2 / 4
    if damping_ratio is None:
        damping_ratio = standard_damping_ratio(restitution)
    if dt is None:
        m_eff = mass.min() / 2
        dt = 0.02 * np.pi * np.sqrt(m_eff / stiffness)
    e = pooled_engine(systems, n, EngineParameters(
        time_step=dt, normal_stiffness=stiffness, tangential_stiffness=stiffness * stiffness_ratio,
        friction=friction, damping_ratio=damping_ratio, pressure=pressure, skin=skin,
        max_diameter=max(1.2, diameter.max()), min_diameter=min(0.8, diameter.min()),
        max_box=max_box, neighbour_capacity=capacity, lever_arm=lever_arm))
    fields = dict(x=x, u=np.asarray(u, float), diameter=diameter, mass=mass,
                  inertia=mass * diameter**2 / 8,
                  omega=np.zeros(n) if omega is None else np.asarray(omega, float),
                  theta=np.zeros(n) if theta is None else np.asarray(theta, float))
    for name, arr in fields.items():
        load(getattr(e, name), np.stack([arr] * systems))
    for b in range(systems):
        e.set_box(b, box[0], box[1], offset)
        e.set_system(b, mode=MODE_SHEAR, running=1, shear_rate=shear_rate, force_target=force,
                     force_now=force, baro_coef=0.0, loco_time=0.0, ramp_strain=0.0)
    e.init_system_sums()
    e.refresh()
    return e


@pytest.fixture
def engine_factory():
    return make_engine


TINY_RUN_GRAINS = 40


@pytest.fixture(scope="session")
def tiny_run_file(tmp_path_factory):
    """One tiny active run file (N = 40, A = 0.5, strain 0.3: 4 frames, 15 kymograph lines)
    for the tests that read, render or export run files."""
    from activegran import config
    from activegran.simulation import Simulation

    path = tmp_path_factory.mktemp("tiny_run") / "run.h5"
    cfg = config.load(None, {
        "system.particles": TINY_RUN_GRAINS, "flow.inertial_number": 0.1, "flow.activity": 0.5,
        "run.strain": 0.3, "run.transient_strain": 0.0, "preparation.duration": 2.0,
        "run.frame_interval": 0.1, "run.kymograph_interval": 0.02,
        # t_c/50: the run's last step then falls on a frame (at t_c/25 it comes two steps
        # after the frame at strain 0.29994, and the final state makes a fifth frame)
        "run.time_step_fraction": 0.02,
    })
    Simulation(cfg).run(outputs=[str(path)])
    return path


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true",
                     help="also run the slow tests: end-to-end runs in processes of their own, "
                          "statistical checks, the stored-trajectory and precision matrices "
                          "(.ci/run runs them)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="slow: python -m pytest --run-slow runs it")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
