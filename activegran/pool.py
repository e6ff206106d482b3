"""Engines reused within a process: a Simulation that is gone leaves its Engine to the next one
of the same shape.

Taichi compiles an Engine's kernels for that Engine's own fields, so every new Engine costs
seconds of compilation the first time its kernels run (its offline cache only helps the first
Engine of a shape in a later process).  A process that makes several Simulations of one shape
one after the other (a notebook's cells run again, a sweep worker's groups, the test suite)
would compile them again each time; instead :func:`lend` gives it the Engine of one that is
gone, put back in the state of a new one (:meth:`Engine.renew`: every field zero, the new
contact constants and time step, which live in fields): the same numbers, bit for bit, as a new
Engine (``tests/test_simulation.py`` checks it).

The shape of an Engine is what its kernels are compiled for: the batch size, the number of
grains, and the parameters that size fields or enter kernels as constants (pressure, skin,
diameters, largest box, neighbour capacity, histogram bins, block size, parallel form).  An
Engine goes back when its owner (a Simulation) is garbage (:func:`lend_to`) or when
:func:`give_back` is called; a restart of Taichi (:func:`activegran.backend.restart`) makes
every Engine before it invalid, and the pool starts afresh.  An Engine belongs to its owner:
code that keeps ``sim.engine`` after dropping ``sim`` may find it lent to another.
"""

from __future__ import annotations

import gc
import weakref

from . import backend
from .engine import Engine, EngineParameters

_SPARE: dict = {}      # shape -> [engines not lent now]
_LENT: dict = {}       # id(engine) -> (shape, engine)
_LEASES: dict = {}     # id(engine) -> the finalizer that gives it back with its owner
_SESSION: list = [None]


def shape(systems: int, particles: int, params: EngineParameters) -> tuple:
    """What an Engine's kernels are compiled for (two engines of one shape can swap)."""
    return (int(systems), int(particles), params.pressure, params.skin, params.max_diameter,
            params.min_diameter, tuple(params.max_box), params.neighbour_capacity,
            params.histogram_bins, params.block_size, params.parallel)


def _fresh_session():
    """Forget the engines of an earlier Taichi session (invalid after a restart)."""
    now = backend.session()
    if _SESSION[0] != now:
        _SPARE.clear()
        _LENT.clear()
        _LEASES.clear()
        _SESSION[0] = now


def lend(systems: int, particles: int, params: EngineParameters) -> Engine:
    """An Engine as if new (``Engine(systems, particles, params)``), reused where one of this
    shape is free; it stays lent until :func:`give_back`."""
    backend.ensure()
    _fresh_session()
    key = shape(systems, particles, params)
    if not _SPARE.get(key) and any(k == key for k, _ in _LENT.values()):
        gc.collect()   # owners in reference cycles, unreachable but not yet collected
    spare = _SPARE.get(key)
    if spare:
        e = spare.pop()
        e.renew(params)
    else:
        e = Engine(systems, particles, params)
    _LENT[id(e)] = (key, e)
    return e


def give_back(engine: Engine):
    """Make a lent Engine free for the next :func:`lend` of its shape (its owner is done)."""
    entry = _LENT.pop(id(engine), None)
    if entry is not None and _SESSION[0] == backend.session():
        key, e = entry
        _SPARE.setdefault(key, []).append(e)


def lend_to(owner, systems: int, particles: int, params: EngineParameters) -> Engine:
    """:func:`lend`, given back when ``owner`` is garbage."""
    e = lend(systems, particles, params)
    _LEASES[id(e)] = weakref.finalize(owner, _return, e)
    return e


def relend(owner, engine: Engine, params: EngineParameters) -> Engine:
    """``owner`` gives ``engine`` back now and takes one of its size made with ``params``
    instead (:func:`lend_to`)."""
    lease = _LEASES.pop(id(engine), None)
    if lease is not None:
        lease.detach()
    give_back(engine)
    return lend_to(owner, engine.B, engine.N, params)


def _return(engine: Engine):
    _LEASES.pop(id(engine), None)
    give_back(engine)
