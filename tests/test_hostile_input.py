"""Hostile input (issue "Nothing lost", item 4): configs, CLI flags, sweep files, run files.

Hypothesis feeds wrong types, out-of-range and missing values, unknown keys, huge sizes and
damaged or foreign files to the parsers, the readers and ``activegran.cli.main`` (called in
this process: Taichi starts once).  Every case must end in the tool's own one-line error
(exit code 2 on the command line) or in a valid result, never in a traceback from inside
Taichi, h5py or numpy.  No example may run a simulation, draw a picture or write a report:
those entry points are replaced by stand-ins (``no_work``) while the CLI is fuzzed.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io as stdio
import json
import math
import re
import shutil
import time
import tomllib
import zlib
from pathlib import Path
from types import SimpleNamespace
from unittest import mock

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from activegran import config, io, sweep
from activegran.analysis.report import REQUIRED_COLUMNS
from activegran.cli import main
from activegran.frame import Box

FUZZ = settings(max_examples=40, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                       HealthCheck.data_too_large])

SECTION_KEYS = {sec: {f.name: f for f in dataclasses.fields(cls)}
                for sec, cls in config._SECTION_CLASSES.items()}
SECTIONS = list(SECTION_KEYS)
DOTTED = [f"{sec}.{key}" for sec, fields in SECTION_KEYS.items() for key in fields]


# --------------------------------------------------------------------------- values
HUGE = [10**9, 10**12, 2**31, 2**63, 10**30, -10**30, 10**400]
ODD = [math.nan, math.inf, -math.inf, -1, -1.0, 0, 0.0, -0.0, 1e-300, 5e-324, 1e300, 0.5, 1.5,
       "", "1", "abc", "1e3", "nan", "\n", "x\ny", "\x00", "\u2028", "é"]
scalars = st.one_of(st.sampled_from(HUGE + ODD), st.booleans(), st.integers(),
                    st.floats(), st.text(max_size=6))
garbage = st.one_of(scalars, st.none(), st.lists(scalars, max_size=3),
                    st.dictionaries(st.text(max_size=4), scalars, max_size=2))
names = st.one_of(st.text(max_size=8), st.sampled_from(["", " ", "x\ny", "system\n", "a.b.c", "\u2028",
                                                        "'", "\\", "system.", ".particles"]))


def plausible(f: dataclasses.Field):
    """Values a researcher would write for this key (mostly valid)."""
    d = f.default
    if isinstance(d, bool):
        return st.booleans()
    if isinstance(d, str):
        return st.sampled_from([*(f.metadata.get("choices") or (d,)), "bogus"])
    if isinstance(d, int):
        return st.sampled_from(sorted({d, max(0, d // 2), d + 1, 2 * d}))
    return st.sampled_from([d, d / 2, 2 * d, d + 0.1])


def value_for(sec, key):
    f = SECTION_KEYS.get(sec, {}).get(key)
    return garbage if f is None else st.one_of(plausible(f), plausible(f), garbage)


@st.composite
def config_dicts(draw):
    """(nested {section: {key: value}}, dotted overrides): known and unknown, good and bad."""
    data = {}
    for _ in range(draw(st.integers(0, 4))):
        sec = draw(st.one_of(st.sampled_from(SECTIONS), st.sampled_from(SECTIONS), names))
        if draw(st.integers(0, 9)) == 0:
            data[sec] = draw(garbage)
            continue
        body = data.get(sec) if isinstance(data.get(sec), dict) else {}
        known = list(SECTION_KEYS.get(sec, {}))
        for _ in range(draw(st.integers(0, 4))):
            key = draw(st.one_of(st.sampled_from(known), st.sampled_from(known), names)
                       if known else names)
            body[key] = draw(value_for(sec, key))
        data[sec] = body
    overrides = {}
    for _ in range(draw(st.integers(0, 3))):
        key = draw(st.one_of(st.sampled_from(DOTTED), names))
        sec, _, name = key.partition(".")
        overrides[key] = draw(value_for(sec, name))
    return data, overrides


# --------------------------------------------------------------------------- TOML text
def toml_key(k) -> str:
    return json.dumps(str(k))


def toml_value(v) -> str:
    if v is None:
        return '"None"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + " }"
    return json.dumps(repr(v))


def toml_text(data: dict) -> str:
    """TOML for a nested dict: top-level values first, then one [table] per dict value."""
    lines = [f"{toml_key(k)} = {toml_value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"[{toml_key(k)}]")
            lines += [f"{toml_key(a)} = {toml_value(b)}" for a, b in v.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- assertions
def one_line_naming(message: str, candidates=()):
    """A one-line message that names one of ``candidates`` (when any are given)."""
    assert message.strip(), "empty message"
    assert len(message.splitlines()) == 1 and "\n" not in message, repr(message)
    assert "Traceback" not in message
    if candidates:
        forms = ({config.one_line_text(c) for c in candidates} | {repr(c) for c in candidates}
                 | {repr(c)[1:-1] for c in candidates} | {f"[{c}]" for c in candidates})
        forms.discard("")
        assert not forms or any(f in message for f in forms), (message, sorted(candidates))


def mentioned(data, overrides) -> set[str]:
    out = set()
    if isinstance(data, dict):
        for sec, body in data.items():
            out.add(str(sec))
            if isinstance(body, dict):
                out |= {f"{sec}.{k}" for k in body}
    for key in overrides or {}:
        out.add(str(key))
    return out


class Forbidden:
    """Stands in for work no hostile example may start (a simulation, a sweep run)."""

    def __init__(self, *args, **kwargs):
        raise AssertionError(f"a hostile-input example reached real work: {args!r:.200}")

    from_checkpoint = classmethod(lambda cls, *a, **k: cls(*a, **k))


def _written(*args, **kwargs):
    """Stand-in for the picture writers: the output path, nothing drawn."""
    return next(a for a in args if isinstance(a, Path))


@contextlib.contextmanager
def no_work():
    from activegran import backend, simulation
    from activegran.analysis import report
    from activegran.render import commands, raster

    def fake_report(index, out_dir, **kwargs):
        return SimpleNamespace(files=(), out_dir=Path(out_dir))

    with contextlib.ExitStack() as stack:
        stack.enter_context(mock.patch.object(simulation, "Simulation", Forbidden))
        if hasattr(backend, "restart"):  # bench comparing thread counts: Taichi restarted
            stack.enter_context(mock.patch.object(backend, "restart", Forbidden))
        stack.enter_context(mock.patch.object(sweep, "run", Forbidden))
        stack.enter_context(mock.patch.object(raster, "SnapshotRenderer", lambda *a, **k: None))
        for name in ("write_snapshot", "write_kymograph", "write_run_video", "write_growing_kymograph"):
            stack.enter_context(mock.patch.object(commands, name, _written))
        stack.enter_context(mock.patch.object(report, "make_report", fake_report))
        yield


def cli(*argv) -> tuple[int, str, str]:
    """``activegran ARGV`` in this process: (exit code, stdout, stderr)."""
    out, err = stdio.StringIO(), stdio.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), no_work():
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:
            rc = exc.code
    return rc, out.getvalue(), err.getvalue()


def check_cli(argv, allowed=(2,), candidates=()) -> tuple[int, str, str]:
    rc, out, err = cli(*argv)
    assert rc in allowed, (argv, rc, out[-500:], err[-500:])
    if rc == 2:
        assert err.startswith("activegran"), (argv, err)
        one_line_naming(err.rstrip("\n"), candidates)
    else:
        assert "Traceback" not in err, (argv, err)
    return rc, out, err


# --------------------------------------------------------------------------- 1. configs
@FUZZ
@given(config_dicts())
def test_config_from_dict_gives_a_config_or_one_line_naming_the_key(case):
    data, overrides = case
    try:
        cfg = config.from_dict(data, overrides)
    except config.ConfigError as exc:
        one_line_naming(str(exc), mentioned(data, overrides))
    else:
        assert config.from_dict(tomllib.loads(cfg.to_toml())) == cfg


@FUZZ
@given(st.one_of(config_dicts().map(lambda c: toml_text({**c[0], **{k: v for k, v in c[1].items()}})),
                 st.text(max_size=80), st.binary(max_size=80).map(lambda b: b.decode("latin-1"))),
       st.lists(st.one_of(st.sampled_from(DOTTED), names).flatmap(
           lambda k: st.one_of(garbage.map(toml_value), st.text(max_size=6)).map(lambda v: f"{k}={v}")),
           max_size=3))
def test_config_load_of_any_toml_text_gives_a_config_or_one_line(tmp_path_factory, text, sets):
    path = tmp_path_factory.mktemp("cfg") / "c.toml"
    path.write_text(text, errors="surrogatepass")
    try:
        config.load(path, sets)
    except config.ConfigError as exc:
        one_line_naming(str(exc))


@pytest.mark.parametrize("overrides, key", [
    ({"system.particles": 10**9}, "system.particles"),
    ({"system.particles": 10**12}, "system.particles"),
    ({"system.particles": 1e12}, "system.particles"),
    ({"system.particles": 10**400}, "system.particles"),
    ({"system.particles": 10**7, "engine.neighbour_capacity": 1024}, "engine.neighbour_capacity"),
    ({"engine.neighbour_capacity": 10**9}, "engine.neighbour_capacity"),
    ({"engine.histogram_bins": 10**9}, "engine.histogram_bins"),
    ({"run.kymograph_width": 10**9}, "run.kymograph_width"),
    ({"run.error_blocks": 10**9}, "run.error_blocks"),
    ({"system.diameter_min": 1e-6}, "system.diameter_min"),
    ({"system.diameter_min": 1e-200, "system.diameter_max": 1e-199}, "system.diameter_min"),
    ({"system.diameter_max": 1e300}, "system.diameter_max"),
    ({"flow.inertial_number": 5e-324}, "flow.inertial_number"),
    ({"flow.inertial_number": 1e-9, "run.strain": 1e6}, "run.strain"),
    ({"preparation.duration": 1e300}, "preparation.duration"),
    ({"contact.stiffness": 1e300}, "contact.stiffness"),
    ({"flow.pressure": 1e300, "system.density": 1e-300}, "flow.pressure"),
    ({"flow.activity": 10**400}, "flow.activity"),
])
def test_huge_sizes_are_refused_before_anything_is_allocated(overrides, key):
    t0 = time.perf_counter()
    with pytest.raises(config.ConfigError) as exc:
        config.load(overrides=overrides)
    assert time.perf_counter() - t0 < 1.0
    one_line_naming(str(exc.value), [key])
    rc, _, err = check_cli(["run", *(a for k, v in overrides.items() for a in ("--set", f"{k}={v}"))])
    assert key in err


def test_what_a_researcher_needs_stays_allowed():
    for n in (11, 1000, 10**6, 10**7):
        assert config.load(overrides={"system.particles": n}).system.particles == n
    for k in (100.0, 1e3, 1e5, 1e6):   # the stiffness study's kappa = k_n / P and beyond
        assert config.load(overrides={"contact.stiffness": k}).contact.stiffness == k
    with pytest.raises(config.ConfigError) as exc:   # softer: overlaps past the health limit
        config.load(overrides={"contact.stiffness": 50.0})
    one_line_naming(str(exc.value), ["contact.stiffness", "allowed [100"])


@pytest.mark.parametrize("over, smallest", [({}, 11), ({"engine.skin": 0.1}, 8),
                                            ({"system.diameter_max": 1.0}, 10)])
def test_too_few_grains_for_their_box_are_refused_before_any_kernel(over, smallest):
    """The box of N grains, once packed, must be wider than twice the neighbour reach; else
    a grain meets two images of one partner (the preparation then failed with an overlap)."""
    assert config.smallest_system(config.load(overrides=over)) == smallest
    config.load(overrides={**over, "system.particles": smallest})
    with pytest.raises(config.ConfigError) as exc:
        config.load(overrides={**over, "system.particles": smallest - 1})
    one_line_naming(str(exc.value), ["system.particles", f"at least {smallest} grains"])
    config.load(overrides={"system.particles": 10**6, "engine.neighbour_capacity": 1024})
    config.load(overrides={"flow.inertial_number": 1e-4, "run.strain": 110.0})  # the paper's slowest
    config.load(overrides={"system.diameter_min": 0.5, "system.diameter_max": 2.0})


def test_huge_integers_and_control_characters_in_toml_stay_one_line(tmp_path):
    path = tmp_path / "c.toml"
    for text in ("[system]\nparticles = 1" + "0" * 5000 + "\n",            # beyond int->str limit
                 '["sys\\ntem"]\nparticles = 3\n', '[system]\n"parti\\ncles" = 3\n',
                 "[flow]\nactivity = 1" + "0" * 400 + "\n"):
        path.write_text(text)
        with pytest.raises(config.ConfigError) as exc:
            config.load(path)
        one_line_naming(str(exc.value))
    with pytest.raises(config.ConfigError) as exc:
        config.load(overrides=["system.particles=1" + "0" * 5000])
    one_line_naming(str(exc.value), ["system.particles"])


# --------------------------------------------------------------------------- 2. CLI
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Small files every CLI example may point at: configs, garbage, a run file, a directory."""
    d = tmp_path_factory.mktemp("hostile")
    (d / "a_dir").mkdir()
    (d / "bad.toml").write_text("[system\nparticles = ")
    (d / "binary.toml").write_bytes(bytes(range(256)) * 4)
    (d / "empty.toml").write_text("")
    (d / "unknown.toml").write_text("[nonsense]\nx = 1\n")
    (d / "wrong_types.toml").write_text('[system]\nparticles = "many"\n')
    (d / "huge.toml").write_text("[system]\nparticles = 1000000000000\n")
    (d / "good.toml").write_text("[system]\nparticles = 40\n")
    (d / "not_hdf5.h5").write_text("this is not HDF5\n" * 50)
    (d / "empty.h5").write_bytes(b"")
    with h5py.File(d / "foreign.h5", "w") as f:
        f.create_dataset("data", data=np.arange(10))
    make_run_file(d / "run.h5")
    return d


def file_choice(files_dir: Path):
    return st.sampled_from(["bad.toml", "binary.toml", "empty.toml", "unknown.toml", "wrong_types.toml",
                            "huge.toml", "good.toml", "not_hdf5.h5", "empty.h5", "foreign.h5",
                            "run.h5", "a_dir", "missing.toml"]).map(lambda n: str(files_dir / n))


floats_text = st.one_of(st.floats().map(repr), st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e999",
                                                                "abc", "", "1,5", "0x10", "--"]))
ints_text = st.one_of(st.integers().map(str), st.sampled_from([str(10**30), "-1", "0", "1.5", "abc", "",
                                                               "1e3", "nan", str(2**63)]))
set_text = st.one_of(
    st.tuples(st.sampled_from(DOTTED), garbage.map(toml_value)).map("=".join),
    st.tuples(names, st.text(max_size=6)).map("=".join), st.text(max_size=12))


@FUZZ
@given(st.data())
def test_config_command_with_garbage_prints_toml_or_one_line(files, data):
    argv = ["config"]
    if data.draw(st.booleans()):
        argv.append(data.draw(file_choice(files)))
    for s in data.draw(st.lists(set_text, max_size=3)):
        argv += ["--set", s]
    rc, out, _ = check_cli(argv, allowed=(0, 2))
    if rc == 0 and len(argv) > 1:
        config.from_dict(tomllib.loads(out))


# Poisons: each makes `activegran run` fail validation whatever precedes it (it is put last).
RUN_POISONS = [["-I", "0"], ["-I", "-0.1"], ["-I", "nan"], ["-I", "inf"], ["-I", "2"], ["-A", "-1"],
               ["-A", "nan"], ["-A", "1e300"], ["-N", "1"], ["-N", "0"], ["-N", "-5"], ["-N", str(10**12)],
               ["-N", str(10**30)], ["--strain", "0"], ["--strain", "-1"], ["--strain", "nan"],
               ["--strain", "1e300"], ["--seed", "-1"], ["--seed", str(2**64)], ["--arch", "tpu"],
               ["--set", "contact.friction=-1"], ["--set", "engine.neighbour_capacity=1e9"],
               ["--set", "system.bogus=1"], ["--set", "bogus.key=1"], ["--set", "nodot=1"],
               ["--set", "engine.skin=[1, 2]"], ["--set", "barostat.enabled=3"],
               ["--set", "contact.lever_arm=nowhere"], ["--set", "run.kymograph_width=1e12"],
               ["-o", "run.txt"], ["-o", "run"], ["-I"], ["--particles", "many"]]


@FUZZ
@given(st.data())
def test_run_with_invalid_values_fails_in_one_line_before_any_simulation(files, data):
    argv = ["run"]
    if data.draw(st.booleans()):
        argv.append(data.draw(file_choice(files)))
    for flag, values in (("-I", floats_text), ("-A", floats_text), ("-N", ints_text),
                         ("--strain", floats_text), ("--transient", floats_text), ("--seed", ints_text),
                         ("--arch", st.sampled_from(["cpu", "cuda", "gpu", ""]))):
        if data.draw(st.booleans()):
            argv += [flag, data.draw(values)]
    for s in data.draw(st.lists(set_text, max_size=2)):
        argv += ["--set", s]
    argv += ["-o", str(files / "out.h5"), "-q", *data.draw(st.sampled_from(RUN_POISONS))]
    check_cli(argv)


BENCH_FIRST = ["0", "1", "-5", "abc", "1e3", "1.5", "nan", str(10**12), str(10**30)]


@FUZZ
@given(st.data())
def test_bench_with_bad_values_fails_in_one_line(data):
    argv = ["bench", "--sizes", data.draw(st.sampled_from(BENCH_FIRST))
            + data.draw(st.sampled_from(["", ",1000", ",x", ",,"]))]
    for flag, values in (("--batches", st.sampled_from(["8", "-1", "x", "", "1e9"])),
                         ("--batch-n", ints_text), ("--steps", ints_text), ("--threads", ints_text),
                         ("--arch", st.sampled_from(["cpu", "cuda", "x"])),
                         ("--parallel", st.sampled_from(["auto", "systems,grains", "threads", ",", ""]))):
        if data.draw(st.booleans()):
            argv += [flag, data.draw(values)]
    check_cli(argv)


# --------------------------------------------------------------------------- 3. sweep files
sweep_option_keys = st.sampled_from(["executor", "workers", "threads", "batch", "slurm", "bogus"])
slurm_keys = st.sampled_from(["partition", "time_min", "cpus_per_task", "array_parallelism", "mem_gb",
                              "gpus_per_node", "account", "qos", "setup", "poll_s", "lost_after_s",
                              "bogus"])
small_values = st.one_of(st.sampled_from([0, 1, 2, 8, "local", "slurm", "", ["module load x"]]), garbage)
dotted_keys = st.one_of(st.sampled_from(["flow.inertial_number", "flow.activity", "system.seed",
                                         "run.strain", "system.particles"]),
                        st.sampled_from(DOTTED), st.sampled_from(SECTIONS), names)


def point_values(key):
    sec, _, name = key.partition(".")
    return value_for(sec, name)


point_tables = st.lists(dotted_keys, max_size=3).flatmap(
    lambda keys: st.fixed_dictionaries({k: point_values(k) for k in keys}))
grid_tables = st.lists(dotted_keys, max_size=3).flatmap(
    lambda keys: st.fixed_dictionaries({k: st.one_of(st.lists(point_values(k), max_size=3), garbage)
                                        for k in keys}))
SMALL_BASE = {"system.particles": 20, "run.strain": 1.0, "run.transient_strain": 0.0,
              "preparation.duration": 1.0}
sweep_dicts = st.fixed_dictionaries({}, optional={
    "sweep": st.one_of(garbage, st.dictionaries(sweep_option_keys, st.one_of(
        small_values, st.dictionaries(slurm_keys, small_values, max_size=3)), max_size=3)),
    "base": st.one_of(garbage, st.just(SMALL_BASE),
                      point_tables.map(lambda t: {**SMALL_BASE, **t})),
    "grid": st.one_of(garbage, grid_tables, st.lists(grid_tables, max_size=2)),
    "points": st.one_of(garbage, st.lists(point_tables, max_size=3)),
    "bogus": garbage,
})


def check_sweep(make):
    t0 = time.perf_counter()
    try:
        s = make()
    except config.ConfigError as exc:  # SweepError is one
        one_line_naming(str(exc))
    else:
        assert 0 < len(s.points) <= sweep.MAX_POINTS
    assert time.perf_counter() - t0 < 5.0


@FUZZ
@given(sweep_dicts)
def test_sweep_from_dict_gives_a_sweep_or_one_line(data):
    check_sweep(lambda: sweep.from_dict(data))


@FUZZ
@given(st.one_of(sweep_dicts.map(toml_text), st.text(max_size=80)))
def test_sweep_load_of_any_toml_text_gives_a_sweep_or_one_line(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("sweep") / "s.toml"
    path.write_text(text, errors="surrogatepass")
    check_sweep(lambda: sweep.load(path))


@pytest.mark.parametrize("data", [
    {"grid": {"flow.inertial_number": [0.1] * 300, "flow.activity": [0.0] * 300, "system.seed": [1] * 300}},
    {"grid": [{"flow.activity": [0.0] * 1000, "system.seed": [1] * 100}] * 2},
    {"points": [{"flow.activity": 0.0}] * (sweep.MAX_POINTS + 1)},
])
def test_huge_grids_are_refused_before_any_point_is_made(data):
    t0 = time.perf_counter()
    with pytest.raises(sweep.SweepError) as exc:
        sweep.from_dict({"base": SMALL_BASE, **data})
    assert time.perf_counter() - t0 < 2.0, "the points were enumerated"
    one_line_naming(str(exc.value))


@pytest.mark.parametrize("options, key", [
    ({"workers": 10**30}, "sweep.workers"), ({"threads": -1}, "sweep.threads"),
    ({"batch": 0}, "sweep.batch"), ({"batch": 10**12}, "sweep.batch"),
    ({"slurm": {"mem_gb": math.inf}}, "sweep.slurm.mem_gb"),
    ({"slurm": {"time_min": 10**30}}, "sweep.slurm.time_min"),
    ({"slurm": {"partition": "a\n#SBATCH --x"}}, "sweep.slurm.partition"),
    ({"slurm": {"setup": ["module load x", 3]}}, "sweep.slurm.setup"),
])
def test_out_of_range_sweep_options_are_refused(options, key):
    with pytest.raises(sweep.SweepError) as exc:
        sweep.from_dict({"sweep": options, "base": SMALL_BASE, "grid": {"flow.activity": [0.0]}})
    one_line_naming(str(exc.value), [key])


@pytest.mark.parametrize("flags, name", [
    (["--rate", "0"], "--rate"), (["--rate", "nan"], "--rate"), (["--rate", "inf"], "--rate"),
    (["--rate", "-4e6"], "--rate"), (["--time-min", "-5"], "--time-min"),
    (["--cpus-per-task", "0"], "--cpus-per-task"),
    (["--array-parallelism", str(2**40)], "--array-parallelism"),
    (["--workers", str(10**21)], "--workers"), (["--threads", "-1"], "--threads"),
    (["--batch", "0"], "--batch"),
    (["--partition", "a\nb"], "--partition"),
])
def test_out_of_range_sweep_flags_are_refused_in_one_line(small_sweep, files, flags, name):
    check_cli(["sweep", small_sweep[0], files / "sweep_dir", "--dry-run", *flags], candidates=[name])


@pytest.fixture(scope="module")
def small_sweep(files):
    """A valid two-point sweep file and the ids of its points."""
    path = files / "small_sweep.toml"
    path.write_text(toml_text({"base": SMALL_BASE, "grid": {"flow.activity": [0.0, 0.5]}}))
    return path, [p.id for p in sweep.load(path).points]


SWEEP_FLAGS = {"--workers": ints_text, "--threads": ints_text, "--batch": ints_text,
               "--time-min": ints_text, "--cpus-per-task": ints_text, "--array-parallelism": ints_text,
               "--rate": floats_text, "--executor": st.sampled_from(["local", "slurm", "x"]),
               "--partition": st.text(max_size=5), "--set": set_text}


@FUZZ
@given(st.data())
def test_sweep_dry_run_with_garbage_files_and_flags_lists_points_or_one_line(files, small_sweep, data):
    which = data.draw(st.sampled_from(["fuzzed", "small", "other"]))
    if which == "fuzzed":
        sweep_file = files / "fuzzed_sweep.toml"
        sweep_file.write_text(toml_text(data.draw(sweep_dicts)), errors="surrogatepass")
    elif which == "small":
        sweep_file = small_sweep[0]
    else:
        sweep_file = data.draw(file_choice(files))
    directory = data.draw(st.sampled_from([files / "sweep_dir", files / "run.h5", files / "a_dir",
                                           files / "not" / "yet"]))
    argv = ["sweep", sweep_file, directory, "--dry-run"]
    for flag in data.draw(st.lists(st.sampled_from(sorted(SWEEP_FLAGS)), max_size=3)):
        argv += [flag, data.draw(SWEEP_FLAGS[flag])]
    rc, out, err = check_cli(argv, allowed=(0, 2))
    if rc == 0:
        assert err == "" and out.count("\n") >= 2


# --------------------------------------------------------------------------- 4. run files
def make_run_file(path, n=12, frames=3, samples=6, width=16):
    """A complete run file as activegran writes it (RunWriter: no Taichi)."""
    cfg = config.load(None, {"system.particles": n})
    rng = np.random.default_rng(0)
    d = rng.uniform(0.8, 1.2, n)
    with io.RunWriter(path, cfg.to_toml(), 1, d, np.pi * d**2 / 4,
                      attrs=dict(time_step=1e-3, shear_rate=0.1)) as w:
        for k in range(frames):
            w.append_frame(10 * k, 0.1 * k, Box(5.0, 5.0, 0.1 * k), dict(
                position=rng.uniform(-2.5, 2.5, (n, 2)), velocity=rng.normal(size=(n, 2)),
                theta=rng.uniform(0, 6, n), omega=rng.normal(size=n), delta_z=rng.normal(size=n),
                contact_count=rng.integers(0, 5, n), sliding_count=rng.integers(0, 2, n)))
        for k in range(samples):
            w.append_observables(5 * k, 0.05 * k, dict(strain=0.005 * k, mu=0.3, phi=0.8, box_lx=5.0))
        for k in range(2):
            w.append_observables(5 * k, 0.05 * k, dict(kymograph=rng.normal(size=width).astype(np.float32)))
        summary = {c: 0.5 for c in REQUIRED_COLUMNS}
        summary["dz_hist"] = np.arange(6)
        w.write_summary(summary)
    return path


def global_heaps(data: bytes) -> list[tuple[int, int]]:
    """(start, end) of every HDF5 global heap collection (variable-length strings) in a file."""
    out = []
    for m in re.finditer(b"GCOL", data):
        size = int.from_bytes(data[m.start() + 8:m.start() + 16], "little")
        out.append((m.start(), m.start() + max(size, 16)))
    return out


def hdf5_structures(data: bytes) -> list[int]:
    """Offsets of the B-trees, symbol tables and local heaps (the group/dataset indexes)."""
    return [m.start() for m in re.finditer(b"TREE|SNOD|HEAP", data)]


FOREIGN_NAMES = ["h5md", "particles", "observables", "parameters", "summary", "data", "x y"]
damage = st.one_of(
    st.tuples(st.just("truncated"), st.floats(0, 1, exclude_max=True)),
    st.tuples(st.just("random"), st.binary(max_size=2048), st.booleans()),
    st.tuples(st.just("empty")),
    st.tuples(st.just("directory")),
    st.tuples(st.just("missing")),
    st.tuples(st.just("foreign"), st.lists(st.sampled_from(FOREIGN_NAMES), max_size=4, unique=True),
              st.one_of(st.none(), st.sampled_from([1, 999, 0, -1, "1", 1.5, [1, 1], b"x", True]))),
    st.tuples(st.just("schema"), st.sampled_from([999, 1, 3, 0, -1, "one", 1.5, [1, 2], 2**40])),
    st.tuples(st.just("missing member"), st.integers(0, 10**6)),
    st.tuples(st.just("index damaged"), st.integers(0, 10**6), st.integers(0, 40), st.integers(1, 64),
              st.booleans()),
    st.tuples(st.just("bytes damaged"), st.floats(0, 1, exclude_max=True), st.integers(1, 64),
              st.booleans()),
)


def make_damaged(case, good: Path, target: Path) -> Path:
    """``target`` as the damage ``case`` describes, made from the good run file ``good``."""
    kind, *p = case
    data = good.read_bytes()
    if target.is_dir():
        shutil.rmtree(target)
    elif target.exists():
        target.unlink()
    rng = np.random.default_rng(zlib.crc32(repr(case).encode()))
    if kind == "truncated":
        target.write_bytes(data[: int(p[0] * len(data))])
    elif kind == "random":
        target.write_bytes((b"\x89HDF\r\n\x1a\n" if p[1] else b"") + p[0])
    elif kind == "empty":
        target.write_bytes(b"")
    elif kind == "directory":
        target.mkdir()
    elif kind == "foreign":
        with h5py.File(target, "w") as f:
            for name in p[0]:
                f.create_group(name).attrs["made_by"] = "another program"
            if p[1] is not None:
                f.require_group("h5md").attrs["activegran_schema"] = p[1]
    elif kind == "schema":
        shutil.copyfile(good, target)
        with h5py.File(target, "r+") as f:
            f["h5md"].attrs["activegran_schema"] = p[0]
    elif kind == "missing member":
        shutil.copyfile(good, target)
        with h5py.File(target, "r+") as f:
            members = []
            f.visit(members.append)
            del f[sorted(members)[p[0] % len(members)]]
    elif kind in ("index damaged", "bytes damaged"):
        b = bytearray(data)
        if kind == "index damaged":
            starts = hdf5_structures(data)
            start = starts[p[0] % len(starts)] + p[1]
            p = p[2:]
        else:
            start = int(p[0] * min(len(b), 65536))
            p = p[1:]
        end = start + p[0]
        b[start:end] = rng.bytes(end - start) if p[1] else bytes(end - start)
        target.write_bytes(bytes(b))
    return target


def readers(path):
    """Every way the package reads a run file."""
    from activegran.checkpoint import describe
    from activegran.render.commands import RunPictureData

    def open_close(p):
        with io.open_run(p) as f:
            return f.attrs.get("status")

    def picture_data(p):
        data = RunPictureData.read(p)
        if data.frames:
            data.frame(data.frame_index(-1))
        return data.kymograph()

    return {"open_run": open_close, "read_summary": io.read_summary,
            "read_observables": io.read_observables, "frame_count": io.frame_count,
            "read_frame(-1)": lambda p: io.read_frame(p, -1), "read_frame(0)": lambda p: io.read_frame(p, 0),
            "read_config_text": io.read_config_text, "RunPictureData": picture_data,
            "describe": describe}


@pytest.fixture(scope="module")
def good_run(tmp_path_factory):
    path = make_run_file(tmp_path_factory.mktemp("good") / "good.h5")
    from activegran.checkpoint import describe

    assert io.read_summary(path)["mu"] == 0.5 and io.frame_count(path) == 3
    assert io.read_frame(path, -1).n == 12 and "particles = 12" in io.read_config_text(path)
    assert sweep.inspect_run_file(path)[1] is None and "complete" in describe(path)
    with io.open_run(path) as f:  # the h5py interface the callers of open_run use
        assert f.attrs["status"] == "complete" and "kymograph" in f["observables"]
        assert f["particles/grains/position/value"].shape == (3, 12, 2)
        assert np.asarray(f["particles/grains/diameter"]).shape == (12,)
        assert f.get("nothing") is None and sorted(f) == sorted(f.keys())
    return path


@FUZZ
@given(damage)
def test_damaged_or_foreign_run_files_give_one_line_naming_the_file(tmp_path_factory, good_run, case):
    path = make_damaged(case, good_run, tmp_path_factory.mktemp("damaged") / "run.h5")
    for name, read in readers(path).items():
        try:
            read(path)
        except ValueError as exc:  # RunFileError, or the renderer's own one-line ValueError
            one_line_naming(str(exc), [str(path)])
            if name not in ("RunPictureData", "describe"):
                assert isinstance(exc, io.RunFileError), (name, exc)
    summary, why = sweep.inspect_run_file(path)
    assert (summary is None) == (why is not None)
    if why is not None:
        one_line_naming(why)


@FUZZ
@given(damage, st.data())
def test_info_render_and_resume_of_damaged_files_end_in_one_line(tmp_path_factory, good_run, case, data):
    d = tmp_path_factory.mktemp("cli_damaged")
    path = make_damaged(case, good_run, d / "run.h5")
    check_cli(["info", path], allowed=(0, 2), candidates=[str(path)])
    outputs = data.draw(st.lists(st.sampled_from([
        ["--snapshot", d / "s.png"], ["--kymograph", d / "k.png"], ["--video", d / "v.gif"],
        ["--kymograph-video", d / "kv.gif"], ["--snapshot", d / "s.jpg"], ["--snapshot", d],
        ["--kymograph", path / "under_a_file.png"]]), min_size=0, max_size=2))
    argv = ["render", path, *(a for o in outputs for a in o), "-q"]
    for flag, values in (("--frame", ints_text), ("--width", ints_text), ("--fps", floats_text),
                         ("--quality", floats_text)):
        if data.draw(st.booleans()):
            argv += [flag, data.draw(values)]
    check_cli(argv, allowed=(0, 2))
    check_cli(["run", "--resume", path], allowed=(2,))


def test_the_schema_version_is_in_every_run_file_and_checked(good_run, tmp_path):
    with h5py.File(good_run, "r") as f:
        assert int(f["h5md"].attrs["activegran_schema"]) == io.SCHEMA_VERSION
    other = make_damaged(("schema", 999), good_run, tmp_path / "other.h5")
    with pytest.raises(io.RunFileError, match="schema version 999"):
        io.read_summary(other)
    rc, _, err = check_cli(["info", other], candidates=[str(other)])
    assert "schema version 999" in err


def test_old_schema_files_are_read_with_a_one_line_note(good_run, tmp_path, capsys):
    old = make_damaged(("schema", 1), good_run, tmp_path / "old.h5")
    assert io.read_summary(old)["mu"] == 0.5
    assert io.read_frame(old, -1).n == 12
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "schema version 1" in err and str(old) in err
    rc, _, err = check_cli(["info", old], allowed=(0,), candidates=[str(old)])
    assert "complete" in _ and len(err.strip().splitlines()) <= 1


def test_run_files_hold_no_variable_length_strings(good_run, tmp_path):
    """Strings are stored fixed-length: HDF5 keeps variable-length ones in a global heap, and
    a damaged global heap made HDF5 loop for ever reading them (the config, the status)."""
    data = good_run.read_bytes()
    assert global_heaps(data) == []
    with h5py.File(good_run, "r") as f:
        strings = []
        f.visititems(lambda name, obj: strings.extend(
            f"{name}@{k}" for k, v in obj.attrs.items() if isinstance(v, str)))
        strings += [f"@{k}" for k, v in f.attrs.items() if isinstance(v, str)]
        assert strings == []
        assert f["parameters/config"].dtype.kind == "S"
    # and they read back as text
    with io.open_run(good_run) as f:
        assert f.attrs["status"] == "complete"
    assert io.read_config_text(good_run).startswith("[system]")


# --------------------------------------------------------------------------- analyze
def good_index_rows(n=4) -> tuple[list[str], list[list]]:
    columns = ["point_id", "seed", *REQUIRED_COLUMNS, "dz_hist", "file"]
    rows = []
    for k in range(n):
        row = {c: 0.5 for c in REQUIRED_COLUMNS}
        row.update(point_id=f"p{k}", seed=1, inertial_number=0.01 * (k + 1), activity=0.5 * (k % 2),
                   dz_hist=json.dumps([1, 2, 3]), file=f"points/p{k}.h5")
        rows.append([row[c] for c in columns])
    return columns, rows


index_damage = st.one_of(
    st.tuples(st.just("truncated"), st.floats(0, 1, exclude_max=True)),
    st.tuples(st.just("random"), st.binary(max_size=512)),
    st.tuples(st.just("empty")), st.tuples(st.just("header only")), st.tuples(st.just("directory")),
    st.tuples(st.just("missing")), st.tuples(st.just("utf-16")),
    st.tuples(st.just("drop column"), st.integers(0, 100)),
    st.tuples(st.just("bad cell"), st.integers(0, 10**4), st.one_of(
        st.sampled_from(["", "abc", "nan", "inf", "-1e999", '"', "[1,", "\x00", "1,2", "[[1]]", "{}"]),
        st.text(max_size=6))),
    st.tuples(st.just("huge cell"), st.integers(0, 10**4)),
)


def make_index(case, directory: Path) -> Path:
    if directory.exists():
        shutil.rmtree(directory)
    directory.mkdir(parents=True)
    path = directory / "index.csv"
    kind, *p = case
    columns, rows = good_index_rows()
    text = stdio.StringIO()
    w = csv.writer(text)
    if kind == "drop column":
        k = p[0] % len(columns)
        columns, rows = columns[:k] + columns[k + 1:], [r[:k] + r[k + 1:] for r in rows]
    if kind in ("bad cell", "huge cell"):
        cell = p[0] % (len(rows) * len(columns))
        rows[cell // len(columns)][cell % len(columns)] = p[1] if kind == "bad cell" else "9" * 200_000
    w.writerow(columns)
    if kind != "header only":
        w.writerows(rows)
    good = text.getvalue()
    if kind == "truncated":
        path.write_text(good[: int(p[0] * len(good))])
    elif kind == "random":
        path.write_bytes(p[0])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "directory":
        path.mkdir()
    elif kind == "utf-16":
        path.write_bytes(good.encode("utf-16"))
    elif kind != "missing":
        path.write_text(good)
    return path


@FUZZ
@given(index_damage, st.booleans())
def test_analyze_of_a_damaged_index_reports_or_fails_in_one_line(tmp_path_factory, case, give_csv):
    d = tmp_path_factory.mktemp("analyze") / "sweep"
    path = make_index(case, d)
    check_cli(["analyze", path if give_csv else d, "-o", d / "report"], allowed=(0, 2))


@FUZZ
@given(damage)
def test_sweep_dry_run_names_damaged_point_files_in_one_line(tmp_path_factory, good_run, small_sweep, case):
    d = tmp_path_factory.mktemp("sweep_damaged")
    (d / "points").mkdir()
    sweep_file, ids = small_sweep
    make_damaged(case, good_run, d / "points" / f"{ids[0]}.h5")
    rc, out, err = check_cli(["sweep", sweep_file, d, "--dry-run"], allowed=(0,))
    lines = out.splitlines()
    # stderr: nothing, or the one-line note that a point file has the old schema
    assert len(lines) == len(ids) + 1 and len(err.splitlines()) <= 1
    assert err == "" or (err.startswith("activegran: note:") and "schema version 1" in err)
    assert lines[0].startswith(ids[0]) and lines[0].endswith(("todo", ")"))
