"""Sweeps: file format, ids, batching plan, resume, kill, damaged files, upgrades.

Tiny points (N = 32, strain 0.2, preparation 1 tau) so the cost is mostly the Taichi
start-up of each group; every run here has the same N so compiled kernels are reused
(but the directory of an earlier activegran, tests/data/sweep_v1: N = 24, strain 0.05).
"""

import csv
import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest

from activegran import analysis, config, sweep
from activegran.analysis import cli as analysis_cli
from activegran.config import ConfigError

TINY = """
[sweep]
batch = 2

[base]
"system.particles" = 32
"preparation.duration" = 1.0

[base.run]
strain = 0.2
transient_strain = 0.1
observable_interval = 0.005

[grid]
"flow.inertial_number" = [0.2, 0.4]
"flow.activity" = [0.0, 0.5]
"""


def write_sweep(folder: Path, text: str = TINY) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "tiny.toml"
    path.write_text(text)
    return path


def read_index(directory: Path) -> list[dict]:
    with open(directory / "index.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def rows_by_id(directory: Path) -> dict[str, dict]:
    rows = read_index(directory)
    ids = [r["point_id"] for r in rows]
    assert len(ids) == len(set(ids)), f"a point appears twice in the index: {ids}"
    return {r["point_id"]: r for r in rows}


def leftovers(directory: Path) -> list[str]:
    """Files of the points folder that are neither finished points nor expected."""
    return sorted(p.name for p in (directory / "points").iterdir() if not p.name.endswith(".h5"))


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The 4-point tiny sweep run once with the local executor (2 workers, batched)."""
    root = tmp_path_factory.mktemp("sweep")
    path = write_sweep(root)
    s = sweep.load(path)
    t0 = time.perf_counter()
    report = sweep.run(s, root / "run", progress=False, log=lambda msg: None)
    return dict(path=path, sweep=s, dir=root / "run", report=report,
                seconds=time.perf_counter() - t0)


# --------------------------------------------------------------------------- format (no runs)
def test_sweep_file_points_ids_and_errors(tmp_path):
    s = sweep.load(write_sweep(tmp_path))
    assert len(s.points) == 4
    assert {(p.config.flow.inertial_number, p.config.flow.activity) for p in s.points} == {
        (0.2, 0.0), (0.2, 0.5), (0.4, 0.0), (0.4, 0.5)}
    p = s.points[0]
    assert p.id.startswith("I0.2_A0_") and len(p.id.split("_")[-1]) == 12
    assert sweep.point_id(p.config) == p.id
    # the id follows the effective config, not how the file spells it
    same = sweep.from_dict({
        "base": {"system": {"particles": 32}, "preparation.duration": 1,
                 "run": {"strain": 0.2, "transient_strain": 0.1, "observable_interval": 0.005}},
        "points": [{"flow.inertial_number": 0.2, "flow.activity": 0.0}] * 2,
    })
    assert [q.id for q in same.points] == [p.id]  # duplicates count once
    # a --set override makes new points
    other = sweep.load(write_sweep(tmp_path), ["run.strain=0.25"])
    assert not {q.id for q in other.points} & {q.id for q in s.points}
    # [[grid]]: a union of products
    union = sweep.from_dict({"base": {"system.particles": 32},
                             "grid": [{"flow.inertial_number": [0.1], "flow.activity": [0, 1]},
                                      {"flow.inertial_number": [0.2], "run.strain": [30.0]}]})
    assert len(union.points) == 3
    bad = [
        ({"grid": {"flow.inertial_number": [0.1]}, "base": {"flow.bogus": 1}}, "flow.bogus"),
        ({"grid": {"flow.inertial_number": [2.0]}}, "flow.inertial_number"),
        ({"grid": {"flow.inertial_number": 0.1}}, "non-empty list"),
        ({"base": {"system.particles": 32}}, "no points"),
        ({"sweep": {"executor": "mpi"}, "points": [{"flow.activity": 0}]}, "sweep.executor"),
        ({"sweep": {"order": "random"}, "points": [{"flow.activity": 0}]}, "sweep.order"),
        ({"sweep": {"slurm": {"cpus": 2}}, "points": [{"flow.activity": 0}]}, "sweep.slurm.cpus"),
        ({"points": [{"run.strain": 0.2, "run.transient_strain": 0.19}]}, "error_blocks"),
        ({"grid": {"activity": [0]}}, "section.key"),
    ]
    for data, word in bad:
        with pytest.raises(ConfigError) as err:  # SweepError is a ConfigError (a ValueError)
            sweep.from_dict(data)
        msg = str(err.value)
        assert word in msg and "\n" not in msg, msg
    with pytest.raises(ValueError, match="does not exist"):
        sweep.load(tmp_path / "missing.toml")


def test_plan_groups_batches_equal_inertial_numbers(tmp_path):
    s = sweep.from_dict({
        "base": {"system.particles": 32, "run.strain": 1.0, "run.transient_strain": 0.5},
        "grid": {"flow.inertial_number": [0.01, 0.1], "flow.activity": [0, 0.2, 0.4, 0.6, 0.8]},
        "points": [{"flow.inertial_number": 0.1, "system.particles": 40}],
    })
    groups = sweep.plan_groups(s.points, batch=8, workers=1)
    for g in groups:
        assert len({p.config.flow.inertial_number for p in g}) == 1
        assert len({p.config.system.particles for p in g}) == 1  # shared keys agree
        assert len(g) <= 8
    assert sorted(len(g) for g in groups) == [1, 5, 5]
    assert groups[0][0].config.flow.inertial_number == 0.01  # the costliest first
    # two workers: the I = 0.01 group (10x the work of the others) is split
    split = sweep.plan_groups(s.points, batch=8, workers=2)
    assert sorted(len(g) for g in split if g[0].config.flow.inertial_number == 0.01) == [2, 3]
    assert sorted(p.id for g in split for p in g) == sorted(p.id for p in s.points)
    # order = "cheapest": the same groups, the smallest first
    cheap = sweep.plan_groups(s.points, batch=8, workers=2, order="cheapest")
    assert [[p.id for p in g] for g in cheap] == [[p.id for p in g] for g in split[::-1]]
    opts = sweep.from_dict({"sweep": {"order": "cheapest"}, "points": [{"flow.activity": 0}]})
    assert opts.options.order == "cheapest"


def later_activegran(monkeypatch, section: str, **defaults):
    """Act as a later activegran whose ``[section]`` has these defaults (new keys, or other
    defaults of existing ones): what ``config.from_dict`` builds from then on."""
    cls = config._SECTION_CLASSES[section]
    fields = [(k, type(v), config._p(v)) for k, v in defaults.items()]
    newer = dataclasses.make_dataclass(cls.__name__, fields, bases=(cls,), frozen=True)
    monkeypatch.setitem(config._SECTION_CLASSES, section, newer)


def test_point_ids_name_the_physics_not_the_keys(tmp_path, monkeypatch):
    """An id is the model version and the values that differ from their defaults: a key a
    later activegran adds at its default changes no id; a value, a default or the model
    version that changes the physics changes it."""
    s = sweep.load(write_sweep(tmp_path))
    p = s.points[0]
    text = sweep.physics_text(p.config)
    assert text.splitlines()[0] == f"model_version = {config.MODEL_VERSION}"
    assert "system.particles = 32" in text and "run.strain = 0.2" in text
    assert "contact.friction" not in text and "engine" not in text   # at their defaults
    ids = [q.id for q in s.points]
    assert sweep.stored_point_id(p.toml, config.MODEL_VERSION) == p.id
    with monkeypatch.context() as m:   # a later activegran adds contact.rolling_friction = 0
        later_activegran(m, "contact", rolling_friction=0.0)
        later = sweep.load(write_sweep(tmp_path))
        assert "rolling_friction = 0.0" in later.points[0].toml   # its configs have the key,
        assert [q.id for q in later.points] == ids                 # its ids are the same
        assert sweep.stored_point_id(p.toml, 1) == p.id            # and so are an earlier file's
        rolling = p.config.replace(contact__rolling_friction=0.1)
        assert sweep.point_id(rolling) != p.id                     # a value that is not default
    with monkeypatch.context() as m:   # a later activegran whose contact.friction is 0.5
        later_activegran(m, "contact", friction=0.5)
        assert sweep.stored_point_id(p.toml, 1) != p.id   # an earlier file's point is another one
    with monkeypatch.context() as m:   # a later model: every point is a new one
        m.setattr(config, "MODEL_VERSION", config.MODEL_VERSION + 1)
        assert not set(q.id for q in sweep.load(write_sweep(tmp_path)).points) & set(ids)
        assert sweep.stored_point_id(p.toml, 1) == p.id   # a file says which model wrote it
        assert sweep.stored_point_id(p.toml, config.MODEL_VERSION) != p.id
    assert sweep.stored_point_id("[contact]\nbogus = 1\n", 1) is None   # a key since removed


# --------------------------------------------------------------------------- runs
def test_local_sweep_completes_then_rerun_does_nothing(finished):
    d, report = finished["dir"], finished["report"]
    assert report.ok and len(report.completed) == 4 and not report.failed
    rows = rows_by_id(d)
    assert set(rows) == {p.id for p in finished["sweep"].points}
    assert sorted(p.name for p in (d / "points").iterdir()) == sorted(f"{i}.h5" for i in rows)
    for pid, row in rows.items():
        assert row["file"] == f"points/{pid}.h5" and row["seed"] == "1"
        summary, why = sweep.inspect_run_file(d / row["file"])
        assert why is None
        assert float(row["mu"]) == float(summary["mu"])
    table = analysis.load_index(d)  # what `activegran analyze` reads
    assert set(analysis.REQUIRED_COLUMNS) <= set(table)
    assert table["dz_hist"].shape == (4, 24)
    for verdict in ("stationary", "homogeneous"):   # 1 or 0, with the notes as text
        assert set(table[verdict]) <= {0.0, 1.0} and f"{verdict}_note" in table
    assert np.all(np.isfinite(table["banded_share"]))
    before = (d / "index.csv").read_bytes()
    stats = {p.name: p.stat().st_mtime_ns for p in (d / "points").iterdir()}
    t0 = time.perf_counter()
    again = sweep.run(finished["sweep"], d, progress=False, log=lambda msg: None)
    assert again.ok and again.completed == [] and again.already_done == 4
    assert time.perf_counter() - t0 < 10  # nothing started
    assert (d / "index.csv").read_bytes() == before
    assert {p.name: p.stat().st_mtime_ns for p in (d / "points").iterdir()} == stats


@pytest.mark.slow
def test_killed_sweep_resumes_and_runs_each_point_once(finished, tmp_path):
    d = tmp_path / "killed"
    cmd = [sys.executable, "-m", "activegran.sweep", str(finished["path"]), str(d),
           "--workers", "1", "--batch", "2", "-q"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 300
        while not list((d / "points").glob("*.h5")):
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < deadline, "no point finished in 300 s"
            time.sleep(0.1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker processes
        proc.wait()
    survived = {p.name: p.stat().st_ino for p in (d / "points").glob("*.h5")}
    assert 1 <= len(survived) < 4
    messages = []
    opts = sweep.resolve_options(finished["sweep"].options, workers=1, batch=2)
    report = sweep.run(finished["sweep"], d, options=opts, progress=False, log=messages.append)
    assert report.ok and not report.failed and not report.set_aside, messages
    assert report.already_done == len(survived)
    assert len(report.completed) == 4 - len(survived)
    # the points finished before the kill were kept, not redone
    assert {n: (d / "points" / n).stat().st_ino for n in survived} == survived
    assert leftovers(d) == []  # no .part, no .corrupt-N
    rows = rows_by_id(d)
    reference = rows_by_id(finished["dir"])
    assert set(rows) == set(reference)
    for pid, row in rows.items():  # batched differently, same numbers (same seeds)
        assert row == reference[pid]


def test_damaged_point_files_are_reported_redone_and_kept_aside(finished, tmp_path):
    d = tmp_path / "damaged"
    shutil.copytree(finished["dir"], d)
    reference = rows_by_id(finished["dir"])
    victims = sorted(pid for pid in reference if pid.startswith("I0.4_"))
    truncated, garbage = (d / "points" / f"{pid}.h5" for pid in victims)
    data = truncated.read_bytes()
    truncated.write_bytes(data[: len(data) // 3])
    garbage.write_bytes(b"this is not HDF5\n" * 100)
    messages = []
    report = sweep.run(finished["sweep"], d, progress=False, log=messages.append)
    assert report.ok and sorted(report.completed) == victims
    assert report.set_aside == [str(truncated), str(garbage)] or \
        sorted(report.set_aside) == sorted([str(truncated), str(garbage)])
    for path in (truncated, garbage):
        said = [m for m in messages if str(path) in m]
        assert len(said) == 1 and "\n" not in said[0], messages
        assert "moved aside" in said[0]
        assert path.with_name(path.name + ".corrupt-1").exists()
    assert sorted(leftovers(d)) == sorted(f"{pid}.h5.corrupt-1" for pid in victims)
    assert rows_by_id(d) == reference


def test_cli_functions_and_user_errors(finished, tmp_path, capsys):
    import argparse

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    sweep.add_sweep_parser(sub)
    analysis_cli.add_analyze_parser(sub)
    args = parser.parse_args(["sweep", str(finished["path"]), str(finished["dir"]), "--dry-run"])
    assert sweep.sweep_main(args) == 0
    out = capsys.readouterr().out
    assert sum(line.endswith("  done") for line in out.splitlines()) == 4
    assert "4 points (4 done)" in out and "particle-steps" in out
    args = parser.parse_args(["sweep", str(finished["path"]), str(finished["dir"]), "-q"])
    assert sweep.sweep_main(args) == 0
    assert "4/4 points done (0 new" in capsys.readouterr().out
    args = parser.parse_args(["analyze", str(finished["dir"]), "-o", str(tmp_path / "report")])
    assert analysis_cli.analyze_main(args) == 0
    assert (tmp_path / "report" / "report.md").exists()
    args = parser.parse_args(["analyze", str(tmp_path / "nothing")])
    with pytest.raises(ValueError, match="index.csv does not exist"):
        analysis_cli.analyze_main(args)
    bad = write_sweep(tmp_path / "bad", TINY.replace("batch = 2", "batch = 0"))
    rc = subprocess.run([sys.executable, "-m", "activegran.sweep", str(bad), str(tmp_path / "x")],
                        capture_output=True, text=True)
    assert rc.returncode == 2
    assert rc.stderr.strip().count("\n") == 0 and "sweep.batch" in rc.stderr


class _FakeSimulation:
    """Stands in for Simulation in-process: writes small valid run files; a system with
    A = 0.5 'blows up' (stopped and reported alone, as the real one does)."""

    def __init__(self, configs, threads=None):
        self.configs = list(configs)
        self.failures = {}

    def run(self, outputs, checkpoint=None, checkpoint_every=0.0):
        import numpy as np

        from activegran import io
        from activegran.simulation import SimulationError

        summaries = []
        for b, (cfg, out) in enumerate(zip(self.configs, outputs)):
            with io.RunWriter(out, cfg.to_toml(), cfg.system.seed, np.ones(2), np.ones(2)) as w:
                if cfg.flow.activity == 0.5:
                    self.failures[b] = f"system {b} failed at step 7 of the shear: non-finite"
                    w.set_status("failed", self.failures[b])
                    summaries.append(None)
                    continue
                summary = {k: 0.25 for k in analysis.REQUIRED_COLUMNS}
                summary.update(inertial_number=cfg.flow.inertial_number,
                               activity=cfg.flow.activity, dz_hist=np.arange(24))
                w.write_summary(summary)
                summaries.append(summary)
        if len(self.failures) == len(self.configs):
            raise SimulationError(self.failures[0])
        return summaries


class _InProcessExecutor:
    name = "local"

    def run(self, fn, tasks):
        for k, args in enumerate(tasks):
            yield k, fn(*args), None


def test_failed_points_are_reported_kept_and_retried(tmp_path, monkeypatch):
    import activegran.simulation

    monkeypatch.setattr(activegran.simulation, "Simulation", _FakeSimulation)
    monkeypatch.setattr(sweep.runner, "_make_executor", lambda *a: _InProcessExecutor())
    s = sweep.load(write_sweep(tmp_path))
    d = tmp_path / "run"
    messages = []
    opts = sweep.resolve_options(s.options, workers=1, batch=2)
    report = sweep.run(s, d, options=opts, progress=False, log=messages.append)
    bad = sorted(p.id for p in s.points if p.config.flow.activity == 0.5)
    assert not report.ok and sorted(report.failed) == bad
    # the failing system was stopped alone: the good one of its batch passed
    assert sorted(report.completed) == sorted(p.id for p in s.points if p.id not in bad)
    for pid in bad:
        assert report.failed[pid].startswith("system 1 failed at step 7 of the shear: non-finite")
        assert (d / "points" / f"{pid}.h5.failed-1").exists()
        said = [m for m in messages if m.startswith(f"FAILED {pid}")]
        assert len(said) == 1 and "\n" not in said[0]
    assert set(rows_by_id(d)) == set(report.completed)
    again = sweep.run(s, d, options=opts, progress=False, log=messages.append)
    assert sorted(again.failed) == bad and again.already_done == 2 and not again.completed
    assert (d / "points" / f"{bad[0]}.h5.failed-2").exists()


def test_slurm_executor_needs_submitit_and_sbatch(tmp_path, monkeypatch):
    from activegran.sweep.executors import SlurmExecutor

    monkeypatch.setitem(sys.modules, "submitit", None)  # import submitit -> ImportError
    with pytest.raises(ValueError, match=r"activegran\[slurm\]"):
        list(SlurmExecutor(tmp_path).run(len, [("x",)]))
    monkeypatch.delitem(sys.modules, "submitit")
    monkeypatch.setenv("PATH", str(tmp_path))  # no sbatch here
    with pytest.raises(ValueError, match="sbatch"):
        list(SlurmExecutor(tmp_path).run(len, [("x",)]))


FIXTURE = Path(__file__).parent / "data" / "sweep_v1"   # made by make_fixture.py there


def earlier_sweep_directory(target: Path) -> dict:
    """The killed sweep of tests/data/sweep_v1 (written before point ids named the physics)
    unpacked into ``target``: its files by what they are, and the inode of each."""
    with tarfile.open(FIXTURE / "directory.tar.xz") as tar:
        tar.extractall(target, filter="data")
    points = target / "points"
    files = dict(complete=next(points.glob("I0.2_*.h5")), part=next(points.glob("I0.4_*.h5.part")),
                 checkpoint=next(points.glob("group-*.ckpt")))
    return dict(files, inodes={k: f.stat().st_ino for k, f in files.items()},
                complete_bytes=files["complete"].read_bytes(), index=read_index(target))


@pytest.mark.slow
@pytest.mark.parametrize("later", [False, True], ids=["same-keys", "key-added-later"])
def test_a_sweep_directory_of_an_earlier_activegran_resumes_without_redoing(
        tmp_path, monkeypatch, later):
    """tests/data/sweep_v1: a 2-point sweep killed with its first point done and its second
    one checkpointed, written by the activegran of before point ids named the physics.  Its
    files are adopted under the new ids by their stored configs: the done point is not
    redone (its file only renamed), the other resumes from its checkpoint (into its partial
    file), the index lists both under their new ids.  ``key-added-later``: as a later
    activegran with one config key more (at its default), its worker in this process, and
    one new point that the checkpointed one would be batched with (it resumes alone)."""
    d = tmp_path / "v1"
    old = earlier_sweep_directory(d)
    data = config.read_toml(FIXTURE / "sweep.toml")
    if later:
        later_activegran(monkeypatch, "flow", activity_noise=0.0)
        monkeypatch.setattr(sweep.runner, "_make_executor", lambda *a: _InProcessExecutor())
        data["points"] = [{"flow.inertial_number": 0.4, "flow.activity": 0.5}]
    s = sweep.from_dict(data)
    done, resumed = (next(p for p in s.points if p.config.flow.inertial_number == i
                          and p.config.flow.activity == 0) for i in (0.2, 0.4))
    assert not {p.file_name for p in s.points} & {f.name for f in (d / "points").iterdir()}
    messages = []
    opts = sweep.resolve_options(s.options, workers=1)
    report = sweep.run(s, d, options=opts, progress=False, log=messages.append)
    assert report.ok and not report.failed and not report.set_aside, messages
    assert report.already_done == 1 and resumed.id in report.completed
    assert sorted(report.completed) == sorted(p.id for p in s.points if p is not done)
    new_checkpoint = sweep.group_checkpoint(d / "points", [resumed.id]).name
    assert report.adopted == {old["complete"].name: done.file_name,
                              old["part"].name: f"{resumed.file_name}.part",
                              old["checkpoint"].name: new_checkpoint}, report.adopted
    assert any(m.startswith("adopted 3 file(s)") for m in messages), messages
    final = {p.id: d / "points" / p.file_name for p in s.points}
    # the done point: its file renamed, never rewritten
    assert final[done.id].stat().st_ino == old["inodes"]["complete"]
    assert final[done.id].read_bytes() == old["complete_bytes"]
    # the checkpointed one: continued in its partial file (a fresh start writes a new file)
    assert final[resumed.id].stat().st_ino == old["inodes"]["part"]
    assert leftovers(d) == []   # no partial file, checkpoint or lock under any name
    rows = rows_by_id(d)
    assert set(rows) == {p.id for p in s.points}
    assert {pid: r["file"] for pid, r in rows.items()} == {
        p.id: f"points/{p.file_name}" for p in s.points}
    earlier = old["index"][0]
    assert earlier["point_id"] == old["complete"].name[:-3]
    row = rows[done.id]   # its values kept; columns a later summary has stay empty in it
    assert {k: row[k] for k in earlier if k not in ("point_id", "file")} == {
        k: v for k, v in earlier.items() if k not in ("point_id", "file")}
    assert all(row[k] == "" for k in set(row) - set(earlier))
    again = sweep.run(s, d, options=opts, progress=False, log=messages.append)
    assert again.already_done == len(s.points) and not again.completed and not again.adopted
    # files say which model wrote them: a later model adopts none of them
    monkeypatch.setattr(config, "MODEL_VERSION", config.MODEL_VERSION + 1)
    names = sorted(f.name for f in (d / "points").iterdir())
    assert sweep.runner._adopt(d / "points", sweep.from_dict(data).points) == ({}, [])
    assert sorted(f.name for f in (d / "points").iterdir()) == names


def test_a_checkpointed_group_continues_whole_when_the_sweep_plans_otherwise(
        finished, tmp_path, monkeypatch, capsys):
    """A group killed after its checkpoint, then the sweep resumed with another batch (which
    plans its points one a group): the group continues from its checkpoint, whole, in its
    partial files (not started again one point a group, its work removed), and gives the
    numbers of the uninterrupted sweep."""
    from activegran.errors import Interrupted
    from activegran.simulation import Simulation

    s = finished["sweep"]
    pair = [p for p in s.points if p.config.flow.inertial_number == 0.2]
    d = tmp_path / "replanned"
    points = d / "points"
    points.mkdir(parents=True)
    parts = [points / f"{p.file_name}.part" for p in pair]
    ckpt = sweep.group_checkpoint(points, [p.id for p in pair])

    def stop(sim, step):   # as SIGTERM does, after 70 % of the shear (past its transient)
        if step > 0.7 * sim.make_tracks()[0].total_steps:
            sim.save_checkpoint(ckpt)
            raise Interrupted("stopped")

    sim = Simulation([p.config for p in pair])
    with pytest.raises(Interrupted):
        sim.run(outputs=[str(f) for f in parts], checkpoint=ckpt, checkpoint_every=1e9,
                callback=stop)
    del sim
    inodes = [f.stat().st_ino for f in parts]
    monkeypatch.setattr(sweep.runner, "_make_executor", lambda *a: _InProcessExecutor())
    opts = sweep.resolve_options(s.options, workers=1, batch=1)
    # the dry run says how far the checkpoint got, and counts only the work left
    from activegran.checkpoint import peek
    from activegran.sweep.groups import particle_steps

    at = peek(ckpt)["strain"]
    saved = time.strftime("%Y-%m-%d %H:%M", time.localtime(ckpt.stat().st_mtime))
    assert sweep._dry_run(s, d, opts, 1e6) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    for p, strain in zip(pair, at):
        assert 0.7 * p.config.run.strain < strain < p.config.run.strain
        assert lines[p.id].endswith(f"  todo, checkpointed at strain {strain:.3g} of "
                                    f"{p.config.run.strain:g} ({saved})")
    left = sum(particle_steps(p.config) for p in s.points if p not in pair) + sum(
        p.config.system.particles * sweep.groups.shear_steps(p.config)
        * (1 - strain / p.config.run.strain) for p, strain in zip(pair, at))
    assert lines["4"].startswith("4 points (0 done, 2 resume from checkpoints); 4 to run in "
                                 f"3 group(s): {left:.3g} particle-steps left")
    # activegran info on the group's checkpoint: each system's summary so far
    from activegran.cli import main as cli_main

    assert cli_main(["info", str(ckpt)]) == 0
    described = capsys.readouterr().out
    import h5py

    broken = tmp_path / "broken.ckpt"   # its samples gone: one line, nothing else touched
    shutil.copy(ckpt, broken)
    with h5py.File(broken, "r+") as f:
        del f["tracks/0/samples"]
    assert cli_main(["info", str(broken)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"{broken}: its samples are not readable" in err
    messages = []
    report = sweep.run(s, d, options=opts, progress=False, log=messages.append)
    assert report.ok and not report.failed and len(report.completed) == 4, messages
    assert any("4 point(s) to run in 3 group(s)" in m for m in messages), messages
    assert [(points / p.file_name).stat().st_ino for p in pair] == inodes   # continued
    assert leftovers(d) == []
    assert rows_by_id(d) == rows_by_id(finished["dir"])
    # what info said of the checkpoint is the summary of each finished run's first part
    from activegran.analysis.selection import run_summary

    assert described.startswith(f"{ckpt}: checkpoint of 2 system(s), shear step ")
    for b, (p, strain) in enumerate(zip(pair, at)):
        want = run_summary(points / p.file_name, upto=strain)
        assert (f"  system {b} (I=0.2 A={p.config.flow.activity:g} seed={p.config.system.seed} "
                f"N={p.config.system.particles}): strain {strain:.3g} of "
                f"{p.config.run.strain:g}; so far mu = {want['mu']:.4g} ± {want['mu_err']:.2g}, "
                f"phi = {want['phi']:.4g}") in described, described


def test_a_group_the_threads_cannot_share_evenly_is_named(tmp_path, capsys):
    """Each thread steps whole systems: 3 on 2 threads take the time of 4, 5 on 4 that of 8."""
    from activegran.sweep.groups import uneven_note

    note = uneven_note([[1, 2, 3], [4, 5]], 2)
    assert note.startswith("1 group(s) of 3 point(s) on 2 threads") and "1 more point" in note
    assert "3 more point" in uneven_note([list(range(5))], 4)
    assert uneven_note([[1, 2], [3, 4, 5, 6]], 2) is None          # even
    assert uneven_note([[1]], 2) is None and uneven_note([[1, 2, 3]], 1) is None
    path = write_sweep(tmp_path, TINY.replace('[0.2, 0.4]', '[0.2]').replace(
        '[0.0, 0.5]', '[0.0, 0.25, 0.5]').replace("batch = 2", "batch = 8"))
    assert sweep.main([str(path), str(tmp_path / "d"), "--dry-run", "--workers", "1",
                       "--threads", "2"]) == 0
    assert "note: 1 group(s) of 3 point(s) on 2 threads" in capsys.readouterr().out
    assert sweep.main([str(path), str(tmp_path / "d"), "--dry-run", "--workers", "1",
                       "--threads", "3"]) == 0
    assert "note:" not in capsys.readouterr().out
