"""``engine.precision = float32``: the two-body, conservation and checkpoint tests again in
float32, in a process of their own (Taichi's default float type is fixed per process), and
the one-line error of a second precision in one process."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from activegran import backend
from activegran.config import load
from tests.conftest import PRECISION

ROOT = Path(__file__).resolve().parents[1]
FLOAT32_FILES = ("tests/test_contact.py", "tests/test_conservation.py", "tests/test_checkpoint.py")
FLOAT64_ONLY = "the fixture is a float64 checkpoint"   # tests/test_checkpoint.py


@pytest.mark.slow
@pytest.mark.skipif(PRECISION == "float32", reason="this session is the float32 one")
def test_float32_passes_the_two_body_conservation_and_checkpoint_tests():
    env = dict(os.environ, ACTIVEGRAN_TEST_PRECISION="float32")
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "--run-slow",
                          *FLOAT32_FILES], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=1200)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
    assert " passed" in run.stdout, run.stdout[-2000:]
    # nothing skipped but the tests of a stored float64 checkpoint
    reasons = [line.rsplit(": ", 1)[-1] for line in run.stdout.splitlines()
               if line.startswith("SKIPPED")]
    assert set(reasons) <= {FLOAT64_ONLY}, run.stdout[-2000:]


def test_a_second_precision_in_one_process_is_a_one_line_error():
    other = "float32" if PRECISION == "float64" else "float64"
    with pytest.raises(backend.BackendError, match=f"runs in {PRECISION} in this process; "
                                                   f"start a new process"):
        backend.init(arch="cpu", precision=other)
    from activegran.simulation import Simulation

    cfg = load(overrides={"system.particles": 40, "engine.precision": other})
    with pytest.raises(backend.BackendError, match=f"engine.precision = {other}"):
        Simulation(cfg)
