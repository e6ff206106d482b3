"""Checkpoint / restart: a resumed run is bit-identical to an uninterrupted one."""

import json
import os
import shutil
import signal
from pathlib import Path

import h5py
import numpy as np
import pytest

from activegran import checkpoint, io
from activegran.config import load
from activegran.simulation import Interrupted, Simulation
from tests.conftest import PRECISION

SMALL = {
    "system.particles": 40, "preparation.duration": 0.6, "flow.inertial_number": 0.1,
    "flow.activity": 0.4, "run.strain": 0.3, "run.transient_strain": 0.05,
    "run.observable_interval": 0.01, "run.frame_interval": 0.04,
    "run.kymograph_interval": 0.02, "run.error_blocks": 4,
    "run.swim_windows": 3, "run.swim_window_spacing": 0.03,   # records from strain 0.06
    "engine.precision": PRECISION,   # tests/test_precision.py runs this file in float32 too
}


def small(**kw):
    return load(overrides={**SMALL, **kw})


def series(path) -> dict:
    """Every dataset of a run file (arrays), the parameters' git/version strings aside."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and not name.startswith("parameters"):
                out[name] = obj[()]
        f.visititems(visit)
        out["status"] = io.as_str(f.attrs["status"])
    return out


def assert_same_files(a, b):
    sa, sb = series(a), series(b)
    assert sorted(sa) == sorted(sb)
    for k in sa:
        va, vb = np.asarray(sa[k]), np.asarray(sb[k])
        assert va.shape == vb.shape, k
        assert va.tobytes() == vb.tobytes(), k     # bit for bit (NaN-safe)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("ref")
    sims = Simulation([small(), small(**{"flow.activity": 0.0, "system.seed": 3})])
    summaries = sims.run(outputs=[str(d / "a.h5"), str(d / "b.h5")])
    return d, summaries


def _signal_at(step_wanted, signum=signal.SIGTERM):
    def cb(sim, step):
        if step >= step_wanted and not getattr(cb, "sent", False):
            cb.sent = True
            os.kill(os.getpid(), signum)
    return cb


@pytest.mark.parametrize("stop_at", [0.3, pytest.param(0.7, marks=pytest.mark.slow)])
def test_signal_checkpoint_resume_is_bit_identical(reference, tmp_path, stop_at):
    ref_dir, ref_summaries = reference
    outs = [str(tmp_path / "a.h5"), str(tmp_path / "b.h5")]
    ckpt = tmp_path / "batch.ckpt"
    sim = Simulation([small(), small(**{"flow.activity": 0.0, "system.seed": 3})])
    total = sim.make_tracks()[0].total_steps
    with pytest.raises(Interrupted, match="checkpoint"):
        sim.run(outputs=outs, checkpoint=ckpt, checkpoint_every=1e9,
                callback=_signal_at(int(stop_at * total)))
    assert ckpt.exists() and not ckpt.with_name(ckpt.name + ".tmp").exists()
    with h5py.File(outs[0], "r") as f:
        assert io.as_str(f.attrs["status"]) == "interrupted"
    resumed = Simulation.from_checkpoint(ckpt)
    assert resumed.step_count > 0
    summaries = resumed.run(checkpoint=ckpt)
    assert not ckpt.exists()                       # complete: nothing left to resume
    for s, r in zip(summaries, ref_summaries):
        for k in ("mu", "phi", "coordination", "delta_z", "mu_err"):
            assert s[k] == r[k]
    assert_same_files(outs[0], ref_dir / "a.h5")
    assert_same_files(outs[1], ref_dir / "b.h5")


@pytest.mark.slow
def test_a_run_whose_rows_grew_resumes_into_the_files_of_wide_rows(reference, tmp_path):
    """Begun with 4 slots a row, the batch's rows grow as they fill (activegran.capacity);
    interrupted and resumed from its checkpoint (rows wider than its config's), it writes the
    files of the reference run (16 slots from the start) bit for bit."""
    ref_dir, _ = reference
    outs = [str(tmp_path / "a.h5"), str(tmp_path / "b.h5")]
    ckpt = tmp_path / "batch.ckpt"
    narrow = {"engine.neighbour_capacity": 4}
    configs = [small(**narrow), small(**{"flow.activity": 0.0, "system.seed": 3, **narrow})]
    sim = Simulation(configs)
    total = sim.make_tracks()[0].total_steps
    with pytest.raises(Interrupted, match="checkpoint"):
        sim.run(outputs=outs, checkpoint=ckpt, checkpoint_every=1e9,
                callback=_signal_at(int(0.5 * total)))
    assert sim.engine.neighbours.C > 4
    resumed = Simulation.from_checkpoint(ckpt)
    assert resumed.engine.neighbours.C == sim.engine.neighbours.C
    resumed.run(checkpoint=ckpt)
    assert_same_files(outs[0], ref_dir / "a.h5")
    assert_same_files(outs[1], ref_dir / "b.h5")


@pytest.mark.slow
def test_resume_after_a_crash_discards_rows_written_after_the_checkpoint(reference, tmp_path):
    """A crash between two checkpoints: the file holds more than the checkpoint; resume cuts
    it back and the result is still the uninterrupted run's."""
    ref_dir, _ = reference
    outs = [str(tmp_path / "a.h5"), str(tmp_path / "b.h5")]
    ckpt = tmp_path / "batch.ckpt"
    sim = Simulation([small(), small(**{"flow.activity": 0.0, "system.seed": 3})])
    state = {}

    def crash(s, step):
        if step > 60 and "saved" not in state:
            s.save_checkpoint(ckpt)
            state["saved"] = step
        elif "saved" in state and step > state["saved"] + 40:
            raise RuntimeError("simulated crash")

    with pytest.raises(RuntimeError, match="simulated crash"):
        sim.run(outputs=outs, callback=crash)
    with h5py.File(outs[0], "r") as f:
        assert io.as_str(f.attrs["status"]) == "failed"
    Simulation.from_checkpoint(ckpt).run(checkpoint=ckpt)
    assert_same_files(outs[0], ref_dir / "a.h5")
    assert_same_files(outs[1], ref_dir / "b.h5")


@pytest.mark.slow
def test_checkpoint_in_preparation_resumes(tmp_path):
    cfg = small(**{"preparation.duration": 1.0})
    ref = Simulation(cfg).run(outputs=[str(tmp_path / "ref.h5")])[0]
    sim = Simulation(cfg)
    ckpt = tmp_path / "p.ckpt"
    real_advance = sim.engine.advance
    calls = {"n": 0}

    def advance_then_signal(steps=1):
        calls["n"] += steps
        if calls["n"] - steps < 700 <= calls["n"]:
            os.kill(os.getpid(), signal.SIGINT)
        real_advance(steps)

    sim.engine.advance = advance_then_signal
    with pytest.raises(Interrupted, match="preparation"):
        sim.run(outputs=[str(tmp_path / "p.h5")], checkpoint=ckpt)
    host = checkpoint.peek(ckpt)
    assert host is not None and not host["prepared"] and host["prep_done"] > 0
    s = Simulation.from_checkpoint(ckpt).run(checkpoint=ckpt)[0]
    assert s["mu"] == ref["mu"] and s["phi"] == ref["phi"]
    assert_same_files(tmp_path / "p.h5", tmp_path / "ref.h5")


def test_damaged_checkpoint_is_refused(tmp_path):
    bad = tmp_path / "x.ckpt"
    bad.write_bytes(b"\x89HDF\r\n garbage" * 10)
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        Simulation.from_checkpoint(bad)
    with h5py.File(tmp_path / "other.ckpt", "w") as f:
        f["x"] = 1
    with pytest.raises(ValueError, match="not an activegran checkpoint"):
        Simulation.from_checkpoint(tmp_path / "other.ckpt")
    with pytest.raises(ValueError, match="no checkpoint"):
        Simulation.from_checkpoint(tmp_path / "missing.ckpt")


def test_checkpoint_of_an_earlier_version_is_refused_with_the_fix(tmp_path):
    """A checkpoint written before an engine field existed names the field and what to do."""
    path = tmp_path / "old.ckpt"
    Simulation(small(**{"preparation.duration": 1.0})).save_checkpoint(path)
    with h5py.File(path, "a") as f:
        del f["engine/axis"]
    with pytest.raises(ValueError, match=r"lacks engine field\(s\) axis: .*earlier activegran"):
        Simulation.from_checkpoint(path)


# --------------------------------------------------------------------------- the format
FIXTURE = Path(__file__).parent / "data" / "checkpoint_v1.ckpt"


def test_the_engine_fields_are_the_checkpoint_schema():
    """Every field of an Engine is in checkpoint.ENGINE_FIELDS with the format that first held
    it (a field added without an entry fails here), and the file lists its /engine schema."""
    sim = Simulation(small())
    assert set(sim.engine.fields()) == set(checkpoint.ENGINE_FIELDS)
    for name, (since, default) in checkpoint.ENGINE_FIELDS.items():
        assert 1 <= since <= checkpoint.CHECKPOINT_SCHEMA, name
        assert since == 1 or default is not None, name
    with h5py.File(FIXTURE, "r") as f:
        listed = json.loads(f.attrs["engine_fields"])
        assert sorted(listed) == sorted(f["engine"])
        assert all(list(f["engine"][k].shape) == shape for k, (shape, _) in listed.items())


@pytest.mark.skipif(PRECISION == "float32", reason="the fixture is a float64 checkpoint")
def test_a_stored_checkpoint_of_format_1_resumes(tmp_path):
    """tests/data/checkpoint_v1.ckpt (written by tests/data/make_checkpoint_fixture.py, never
    rewritten): a newer activegran resumes it to the end."""
    ckpt = tmp_path / "v1.ckpt"
    shutil.copy(FIXTURE, ckpt)
    sim = Simulation.from_checkpoint(ckpt)
    assert sim.started and 0 < sim.step_count < sim.tracks[0].total_steps
    summary = sim.run(checkpoint=ckpt)[0]
    assert not ckpt.exists() and sim.tracks[0].done
    assert np.isfinite(summary["mu"]) and 0.5 < summary["phi"] < 0.9


@pytest.mark.skipif(PRECISION == "float32", reason="the fixture is a float64 checkpoint")
def test_a_field_added_later_resumes_older_checkpoints_with_its_default(tmp_path, monkeypatch):
    """A field that format 2 added, with a default: a format-1 checkpoint without it resumes,
    the field set to the default; without a default it is refused naming the field; a format
    newer than this activegran's is refused in one line."""
    ckpt = tmp_path / "old.ckpt"
    shutil.copy(FIXTURE, ckpt)
    with h5py.File(ckpt, "a") as f:
        del f["engine/max_overlap"]
    monkeypatch.setattr(checkpoint, "CHECKPOINT_SCHEMA", 2)
    monkeypatch.setitem(checkpoint.ENGINE_FIELDS, "max_overlap", (2, 0.25))
    sim = Simulation.from_checkpoint(ckpt)
    np.testing.assert_array_equal(sim.engine.largest_overlap(), [0.25])
    del sim
    monkeypatch.setitem(checkpoint.ENGINE_FIELDS, "max_overlap", (1, None))
    with pytest.raises(io.RunFileError, match="lacks engine field.s. max_overlap"):
        Simulation.from_checkpoint(ckpt)
    with h5py.File(ckpt, "a") as f:
        f.attrs["schema"] = 3
    with pytest.raises(io.RunFileError, match="schema 3; this activegran resumes schemas 1 to 2"):
        Simulation.from_checkpoint(ckpt)


def test_an_operation_of_ones_own_is_appended_again_after_a_resume(tmp_path):
    """operations are found by what they are, not by their place: an operation appended in
    front of the defaults acts at its trigger, the defaults still sample; after a resume (which
    makes only the defaults) the same operation appended again goes on where it stopped."""
    from activegran.operations import Periodic, Sampler

    class Count:
        def __init__(self, every):
            self.trigger, self.at_end, self.steps = Periodic(every), False, []

        def act(self, sim, b):
            self.steps.append(sim.step_count)

    count = Count(7)
    ckpt = tmp_path / "c.ckpt"

    def first(sim, step):
        if count not in sim.operations[0]:
            sim.operations[0].insert(0, count)
            first.at = step
        if step >= first.at + 50 and not ckpt.exists():
            sim.save_checkpoint(ckpt)
            raise RuntimeError("stop here")

    sim = Simulation(small(**{"run.strain": 0.1}))
    with pytest.raises(RuntimeError, match="stop here"):
        sim.run(callback=first)
    stopped = sim.step_count
    assert count.steps and all(s % 7 == 0 for s in count.steps)
    resumed = Simulation.from_checkpoint(ckpt)
    assert [type(op).__name__ for op in resumed.operations[0]] == [
        "Sampler", "FrameWriter", "KymographWriter"]
    resumed.operations[0].append(count)
    resumed.run()
    after = [s for s in count.steps if s > stopped]
    assert after and after[0] == (stopped // 7 + 1) * 7
    assert any(isinstance(op, Sampler) for op in resumed.operations[0])
    assert len(resumed.tracks[0].samples) > len(sim.tracks[0].samples)


def test_info_names_a_constant_volume_system_by_its_area_fraction_and_gamma():
    """``activegran info`` on a checkpoint: a pressure-controlled system is ``I=.. A=..``, a
    constant-volume one (barostat off) also its area fraction and ``Gamma = I / sqrt(A)``."""
    from activegran.config import from_dict

    cfg = from_dict({"flow": {"inertial_number": 0.01, "activity": 0.25}})
    assert checkpoint._point_label(cfg) == "I=0.01 A=0.25"
    fixed = cfg.replace(barostat__enabled=False, barostat__area_fraction=0.78)
    assert checkpoint._point_label(fixed) == "phi=0.78 Gamma=0.02, I=0.01 A=0.25"
    assert checkpoint._point_label(fixed.replace(barostat__area_fraction=0.0)).startswith(
        "phi as prepared Gamma=0.02,")
