"""The one way parameters flow in: a frozen, validated config.

Sections mirror docs/model.md; every value is in the units of its section 1
(``d = rho = P = 1`` by default).  Load with :func:`load` (TOML file and/or
``section.key=value`` overrides); every problem raises :class:`ConfigError`
with a one-line message naming the key and what is allowed.  No Taichi here.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .errors import joined, one_line_text, show


class ConfigError(ValueError):
    """A config value, key or file is not acceptable (one-line message, whatever it quotes)."""

    def __init__(self, message=""):
        super().__init__(one_line_text(message))


def _p(default, lo=None, hi=None, lo_open=False, hi_open=False, choices=None, doc=""):
    meta = dict(lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open, choices=choices, doc=doc)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class SystemSection:
    """The grains (docs/model.md section 2)."""

    particles: int = _p(1000, lo=2, hi=50_000_000, doc="number of disks N")
    diameter_min: float = _p(0.8, lo=0.0, lo_open=True, hi=10.0, doc="smallest diameter [d]")
    diameter_max: float = _p(1.2, lo=0.0, lo_open=True, hi=10.0, doc="largest diameter [d]")
    density: float = _p(1.0, lo=0.0, lo_open=True, doc="areal mass density rho")
    body: str = _p("disk", choices=("disk", "sphere"),
                   doc="mass and inertia of a disk, or of a sphere moving in the plane")
    seed: int = _p(1, lo=0, hi=2**63 - 1, doc="seed of the initial state")
    aspect: float = _p(1.0, lo=0.05, hi=20.0, doc="L_x / L_y of the initial cell (1: square)")


@dataclass(frozen=True)
class FlowSection:
    """Imposed shear and activity (docs/model.md sections 1, 4b)."""

    inertial_number: float = _p(0.1, lo=0.0, hi=1.0, lo_open=True, doc="I = gamma_dot d sqrt(rho/P)")
    activity: float = _p(0.0, lo=0.0, hi=10.0, doc="A = F/(P d)")
    pressure: float = _p(1.0, lo=0.0, lo_open=True, doc="target confining pressure P")
    activity_onset: str = _p("abrupt", choices=("abrupt", "ramp"), doc="switch-on of F at shear start")
    activity_ramp_strain: float = _p(1.0, lo=0.0, lo_open=True, doc="strain of a linear ramp")


@dataclass(frozen=True)
class ContactSection:
    """Linear spring-dashpot + tangential spring + Coulomb (docs/model.md section 3)."""

    stiffness: float = _p(1.0e4, lo=100.0, doc="k_n [P] (overlaps ~ P d/k_n; 1e3: same mu, lower delta_Z)")
    restitution: float = _p(0.1, lo=0.0, hi=1.0, lo_open=True, doc="normal restitution e")
    stiffness_ratio: float = _p(0.5, lo=0.0, hi=10.0, doc="k_t / k_n")
    friction: float = _p(0.4, lo=0.0, hi=100.0, doc="Coulomb coefficient mu_p")
    lever_arm: str = _p(
        "contact_point",
        choices=("contact_point", "radius"),
        doc="torque arm: d_i/2 - delta/2 (conserves angular momentum) or d_i/2",
    )
    damping_calibration: str = _p(
        "exact",
        choices=("exact", "standard"),
        doc="exact: gamma_n such that the clipped (never attractive) dashpot restitutes e; "
        "standard: the textbook linear relation (restitution is then higher than e)",
    )


@dataclass(frozen=True)
class BarostatSection:
    """Pressure control on L_y (docs/model.md section 4): dL_y/dt = L_y (s_yy - P)/(K T_b)."""

    enabled: bool = _p(True)
    modulus: float = _p(10.0, lo=0.0, lo_open=True, doc="K [P], effective modulus")
    relaxation_strain: float = _p(0.032, lo=0.0, lo_open=True, doc="T_b * gamma_dot")
    stress: str = _p("contact", choices=("contact", "total"), doc="stress held: contact or +kinetic")
    area_fraction: float = _p(0.0, lo=0.0, hi=0.9, doc="enabled = false: the cell's area "
                              "fraction in the shear (0: as prepared)")


@dataclass(frozen=True)
class LocostatSection:
    """Centre-of-mass control (docs/model.md section 4)."""

    enabled: bool = _p(True)
    reading: str = _p("time", choices=("time", "rate"), doc="constant read as a time or a rate")
    constant: float = _p(8e-4, lo=0.0, lo_open=True, doc="tau units (time) or 1/tau (rate)")


@dataclass(frozen=True)
class PreparationSection:
    """Random gas compressed isotropically to P (docs/model.md section 4b)."""

    area_fraction: float = _p(0.3, lo=0.05, hi=0.6, doc="initial area fraction")
    duration: float = _p(20.0, lo=0.0, doc="compression time [tau]")
    relaxation_time: float = _p(1.0, lo=0.0, lo_open=True, doc="T of the isotropic barostat [tau]")
    modulus: float = _p(10.0, lo=0.0, lo_open=True, doc="K of the isotropic barostat [P]")


@dataclass(frozen=True)
class RunSection:
    """Length, time step and output schedule (docs/model.md sections 5, 6)."""

    strain: float = _p(20.0, lo=0.0, lo_open=True, hi=1e7, doc="total shear strain")
    transient_strain: float = _p(5.0, lo=0.0, doc="strain discarded before averaging")
    time_step_fraction: float = _p(0.04, lo=0.0, hi=0.5, lo_open=True, doc="dt / t_c")
    observable_interval: float = _p(0.02, lo=0.0, lo_open=True, doc="strain between samples")
    frame_interval: float = _p(1.0, lo=0.0, lo_open=True, doc="strain between saved frames")
    kymograph_interval: float = _p(0.05, lo=0.0, lo_open=True, doc="strain between kymograph lines")
    kymograph_width: int = _p(512, lo=8, hi=65536, doc="samples along the line y = 0")
    error_blocks: int = _p(10, lo=2, hi=10000, doc="blocks of the orientation statistics' errors")
    swim_windows: int = _p(24, lo=0, hi=1000,
                           doc="windows of the swim stress (0 = none; docs/model.md 6)")
    swim_window_spacing: float = _p(0.1, lo=0.0, lo_open=True,
                                    doc="strain between the swim stress's windows (rounded to "
                                        "a whole number of samples)")


# engine.parallel: how the threads share a batch (engine.choose_parallel)
PARALLEL = ("auto", "systems", "grains")
# engine.precision: the float type of the grains' physics (backend.init, backend.real)
PRECISIONS = ("float64", "float32")


@dataclass(frozen=True)
class EngineSection:
    """Numerics that do not change the model."""

    arch: str = _p("cpu", choices=("cpu", "cuda"))
    threads: int = _p(0, lo=0, hi=4096, doc="CPU threads (0 = all)")
    precision: str = _p("float64", choices=PRECISIONS,
                        doc="float type of the grains' physics (positions and boxes stay "
                            "float64; docs/performance.md)")
    parallel: str = _p("auto", choices=PARALLEL,
                       doc="how threads share a batch: whole systems each, or the grains of "
                           "every system (auto: by batch and system size, then by timing both "
                           "on the CPU; docs/performance.md)")
    skin: float = _p(0.3, lo=0.0, lo_open=True, hi=5.0, doc="Verlet skin [d]")
    neighbour_capacity: int = _p(16, lo=4, hi=1024, doc="neighbour slots a grain at first (they grow)")
    histogram_bins: int = _p(36, lo=4, hi=3600, doc="bins of the orientation histograms")


@dataclass(frozen=True)
class Config:
    system: SystemSection = field(default_factory=SystemSection)
    flow: FlowSection = field(default_factory=FlowSection)
    contact: ContactSection = field(default_factory=ContactSection)
    barostat: BarostatSection = field(default_factory=BarostatSection)
    locostat: LocostatSection = field(default_factory=LocostatSection)
    preparation: PreparationSection = field(default_factory=PreparationSection)
    run: RunSection = field(default_factory=RunSection)
    engine: EngineSection = field(default_factory=EngineSection)

    def replace(self, **dotted) -> Config:
        """New config with ``section__key=value`` or ``{"section.key": value}`` overrides."""
        return from_dict(to_dict(self), {k.replace("__", "."): v for k, v in dotted.items()})

    def to_toml(self) -> str:
        return to_toml(self)


SECTIONS = {f.name: f.type for f in dataclasses.fields(Config)}
_SECTION_CLASSES = {f.name: f.default_factory for f in dataclasses.fields(Config)}

# The model a config's values describe: bump it when the physics of some config changes (a
# default that changes the physics, a change of the equations of docs/model.md). A sweep point's
# id names it with the values that differ from their defaults (activegran.sweep), and run files
# record it (/parameters@model_version; files without it were written by version 1).
MODEL_VERSION = 1

# Systems advanced together (one launch, B systems) must agree on these keys; everything
# else (I, A, seed, onset, barostat, locostat, run length and output intervals) may differ.
SHARED_SECTIONS = ("contact", "engine", "preparation")
SHARED_KEYS = ("system.particles", "system.diameter_min", "system.diameter_max",
               "system.density", "system.body", "flow.pressure", "run.time_step_fraction")

# Sizes the engine can hold, checked before anything is allocated:
MAX_DISPERSITY = 10.0     # diameter_max / diameter_min: the cell list grows as its square
FIELD_LIMIT = 2**31 - 1   # elements of one Taichi field (32-bit indices): N * neighbour_capacity
MAX_STEPS = 2**52         # time steps a float64 clock can count (t + dt == t beyond)
DENSEST = math.pi / (2 * math.sqrt(3))   # area fraction of the densest disk packing (hexagonal)


def _check_value(where: str, f: dataclasses.Field, value):
    meta = f.metadata
    kind = type(f.default)
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {show(value)}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ConfigError(f"{where} must be an integer, got {show(value)}")
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {show(value)}")
        try:
            number = float(value)
        except OverflowError:  # an int beyond float64
            number = math.inf
        if not math.isfinite(number):
            raise ConfigError(f"{where} must be finite, got {show(value)}")
        value = number
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {show(value)}")
        if meta["choices"] and value not in meta["choices"]:
            raise ConfigError(f"{where} must be one of {', '.join(meta['choices'])}; got {show(value)}")
        return value
    lo, hi = meta["lo"], meta["hi"]
    bad = (
        (lo is not None and (value < lo or (meta["lo_open"] and value == lo)))
        or (hi is not None and (value > hi or (meta["hi_open"] and value == hi)))
    )
    if bad:
        left = "(" if meta["lo_open"] else "["
        right = ")" if meta["hi_open"] else "]"
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        raise ConfigError(f"{where} = {show(value)} is out of range: allowed {left}{lo_s}, {hi_s}{right}")
    return value


def _cross_checks(cfg: Config):
    s = cfg.system
    if s.diameter_max < s.diameter_min:
        raise ConfigError(
            f"system.diameter_max = {s.diameter_max} is below system.diameter_min = {s.diameter_min}"
        )
    if cfg.barostat.area_fraction > 0 and cfg.barostat.enabled:
        raise ConfigError(
            f"barostat.area_fraction = {cfg.barostat.area_fraction} fixes the cell's area: it "
            "needs barostat.enabled = false (a constant-volume run)")
    if cfg.run.transient_strain >= cfg.run.strain:
        raise ConfigError(
            f"run.transient_strain = {cfg.run.transient_strain} must be below run.strain = "
            f"{cfg.run.strain}: nothing would be averaged"
        )
    if s.diameter_max > MAX_DISPERSITY * s.diameter_min:
        raise ConfigError(
            f"system.diameter_max / system.diameter_min = {s.diameter_max / s.diameter_min:.3g} "
            f"is above {MAX_DISPERSITY:g} (the cell list grows as its square): narrow the range"
        )
    slots = s.particles * cfg.engine.neighbour_capacity
    if slots > FIELD_LIMIT:
        raise ConfigError(
            f"system.particles * engine.neighbour_capacity = {slots:.3g} is above {FIELD_LIMIT} "
            "(the neighbour list is one Taichi field with 32-bit indices): lower one of them"
        )
    _clock_checks(cfg)
    _size_check(cfg)


def smallest_system(cfg: Config) -> int:
    """The fewest grains whose box stays wider than twice the neighbour reach
    (``diameter_max + engine.skin``) at the densest packing (area fraction
    :data:`DENSEST`): below that a grain meets two images of one partner, which the
    neighbour list cannot hold."""
    reach = cfg.system.diameter_max + cfg.engine.skin
    return math.floor((2 * reach) ** 2 * DENSEST / _mean_grain_area(cfg.system)) + 1


def _mean_grain_area(s: SystemSection) -> float:
    """Mean disk area for diameters uniform in [diameter_min, diameter_max]."""
    return math.pi / 4 * (s.diameter_min**2 + s.diameter_min * s.diameter_max
                          + s.diameter_max**2) / 3


def _size_check(cfg: Config):
    n = smallest_system(cfg)
    if cfg.system.particles < n:
        s = cfg.system
        side = math.sqrt(s.particles * _mean_grain_area(s) / DENSEST)
        raise ConfigError(
            f"system.particles = {s.particles} is too few: their box (side about {side:.2g} d "
            f"once packed) is narrower than twice the neighbour reach, system.diameter_max + "
            f"engine.skin = {s.diameter_max + cfg.engine.skin:g} d; use at least {n} grains")


def _clock_checks(cfg: Config):
    """A finite, positive time step and shear rate, and a step count a float64 clock holds."""
    from .units import collision_time, shear_rate

    s, r = cfg.system, cfg.run
    rate = shear_rate(cfg.flow.inertial_number, cfg.flow.pressure, s.density)
    dt = r.time_step_fraction * collision_time(cfg)   # as units.derive
    if not (math.isfinite(dt) and dt > 0):
        raise ConfigError(
            f"the time step from system.diameter_min, system.density and contact.stiffness is "
            f"{dt:g}: bring them back towards their defaults")
    if not (math.isfinite(rate) and rate > 0):
        raise ConfigError(
            f"the shear rate from flow.inertial_number, flow.pressure and system.density is "
            f"{rate:g}: bring them back towards their defaults")
    steps = r.strain / (rate * dt) if rate * dt > 0 else math.inf
    steps += cfg.preparation.duration / dt
    if steps > MAX_STEPS:
        raise ConfigError(
            f"the run needs {steps:.3g} time steps, more than a float64 clock counts "
            f"({MAX_STEPS:.3g}): run.strain = {r.strain:g} at flow.inertial_number = "
            f"{cfg.flow.inertial_number:g} plus preparation.duration = {cfg.preparation.duration:g}, "
            f"with steps of {dt:.3g} (from run.time_step_fraction, system.diameter_min, "
            "system.density, contact.stiffness); shorten the run"
        )


def from_dict(data: dict, overrides: dict | None = None) -> Config:
    """Build a validated Config from nested ``{section: {key: value}}`` plus dotted overrides."""
    if not isinstance(data, dict):
        raise ConfigError("config must be a table of sections")
    merged: dict = {}
    for sec, body in data.items():
        if sec not in SECTIONS:
            raise ConfigError(f"unknown config section [{sec}]: allowed {', '.join(SECTIONS)}")
        if not isinstance(body, dict):
            raise ConfigError(f"config section [{sec}] must be a table, got {body!r}")
        merged[sec] = dict(body)
    for key, value in (overrides or {}).items():
        if not isinstance(key, str):
            raise ConfigError(f"config key {show(key)} must be a string section.key")
        sec, _, name = key.partition(".")
        if not name or sec not in SECTIONS:
            raise ConfigError(f"unknown config key {key!r}: use section.key, sections {', '.join(SECTIONS)}")
        merged.setdefault(sec, {})[name] = value
    sections = {}
    for sec, cls in _SECTION_CLASSES.items():
        body = merged.get(sec, {})
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for name in body:
            if name not in fields:
                raise ConfigError(
                    f"unknown config key {sec}.{name}: allowed {', '.join(sorted(fields))}"
                )
        kwargs = {name: _check_value(f"{sec}.{name}", fields[name], v) for name, v in body.items()}
        sections[sec] = cls(**kwargs)
    cfg = Config(**sections)
    _cross_checks(cfg)
    return cfg


def parse_override(text: str) -> tuple[str, object]:
    """``"section.key=value"`` with the value read as TOML (bare words become strings)."""
    key, eq, raw = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except ValueError:  # not TOML (TOMLDecodeError), or an integer of too many digits
        value = raw
    return key, value


def read_toml(path, what: str = "config file", error=ConfigError) -> dict:
    """A TOML file as a dict; a missing or malformed file raises ``error`` in one line."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise error(f"{what} {p} does not exist") from None
    except IsADirectoryError:
        raise error(f"{what} {p} is a directory: give a TOML file") from None
    except OSError as exc:
        raise error(f"{what} {p} cannot be read: {exc.strerror or exc}") from None
    except ValueError as exc:  # TOMLDecodeError, UnicodeDecodeError, an int of too many digits
        message = joined(exc)
        raise error(f"{what} {p} is not valid TOML: {message}") from None


# A run whose strain is not above the default transient would average nothing: when the strain is
# set but the transient is not, ``load_run`` discards this fraction of the strain instead.
SHORT_RUN_TRANSIENT_FRACTION = 0.25


def load_run(path: str | Path | None = None,
             overrides: dict | list | None = None) -> tuple[Config, str | None]:
    """:func:`load` for ``activegran run``: short runs just work.

    When ``run.strain`` is set (file or overrides) but ``run.transient_strain`` is not, and the
    strain is not above the default transient, the transient becomes
    ``SHORT_RUN_TRANSIENT_FRACTION`` of the strain.  Returns the config and a one-line note
    saying so (None when the transient was not touched).
    """
    data = read_toml(path) if path is not None else {}
    if isinstance(overrides, (list, tuple)):
        overrides = dict(parse_override(o) for o in overrides)
    overrides = dict(overrides or {})
    run = data.get("run") if isinstance(data, dict) and isinstance(data.get("run"), dict) else {}
    strain = overrides.get("run.strain", run.get("strain"))
    default = RunSection.transient_strain
    note = None
    if ("run.transient_strain" not in overrides and "transient_strain" not in run
            and isinstance(strain, (int, float)) and not isinstance(strain, bool)
            and 0 < strain <= default):
        transient = SHORT_RUN_TRANSIENT_FRACTION * float(strain)
        overrides["run.transient_strain"] = transient
        note = (f"run.strain = {strain:g} is not above the default transient ({default:g}): the "
                f"first {transient:g} (1/{1 / SHORT_RUN_TRANSIENT_FRACTION:g} of the strain) is "
                f"discarded; --transient STRAIN chooses it")
    return from_dict(data, overrides), note


def load(path: str | Path | None = None, overrides: dict | list | None = None) -> Config:
    """Config from an optional TOML file, then overrides (dict or list of ``k=v`` strings)."""
    data = read_toml(path) if path is not None else {}
    if isinstance(overrides, (list, tuple)):
        overrides = dict(parse_override(o) for o in overrides)
    return from_dict(data, overrides)


def to_dict(cfg: Config) -> dict:
    return {sec: dataclasses.asdict(getattr(cfg, sec)) for sec in SECTIONS}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v)
    return str(v)


def to_toml(cfg: Config) -> str:
    """The full effective config as TOML text (round-trips through :func:`load`)."""
    lines = []
    for sec, body in to_dict(cfg).items():
        lines.append(f"[{sec}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in body.items())
        lines.append("")
    return "\n".join(lines)


def describe() -> str:
    """Every key with its default, range and meaning (for ``activegran config``)."""
    out = []
    for sec, cls in _SECTION_CLASSES.items():
        out.append(f"[{sec}]")
        for f in dataclasses.fields(cls):
            m = f.metadata
            rng = ""
            if m.get("choices"):
                rng = " | ".join(m["choices"])
            elif m.get("lo") is not None or m.get("hi") is not None:
                lo = m["lo"] if m["lo"] is not None else "-inf"
                hi = m["hi"] if m["hi"] is not None else "inf"
                rng = f"{lo} .. {hi}"
            out.append(f"  {f.name} = {_toml_value(f.default)}   # {m.get('doc', '')} {rng}".rstrip())
    return "\n".join(out)


def _flat(cfg: Config) -> dict:
    return {f"{s}.{k}": v for s, body in to_dict(cfg).items() for k, v in body.items()}


def check_batch(configs) -> None:
    """Systems advanced together must agree on the shared keys (grains, contact law, numerics)."""
    base = _flat(configs[0])
    for n, cfg in enumerate(configs[1:], start=1):
        for key, value in _flat(cfg).items():
            shared = key in SHARED_KEYS or key.split(".")[0] in SHARED_SECTIONS
            if shared and value != base[key]:
                raise ValueError(
                    f"system {n} differs from system 0 in {key} ({value!r} vs {base[key]!r}): "
                    f"systems of one batch share the grains, contact law and numerics"
                )
