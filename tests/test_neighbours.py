"""The cell-grid Verlet list equals an O(N^2) brute force on sheared boxes (docs/model.md 4)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from activegran import geometry
from tests.conftest import give_back, make_engine

N = 48
SKIN = 0.3


def brute_force(x, d, lx, ly, offset):
    pairs = set()
    for i in range(len(x)):
        dr, _ = geometry.displacement(x[i], x, lx, ly, offset)
        reach = 0.5 * (d[i] + d) + SKIN
        for j in np.nonzero(np.sum(dr**2, axis=1) < reach**2)[0]:
            if j != i:
                pairs.add((i, int(j)))
    return pairs


def listed(e, b=0):
    nb, cnt = e.neighbours.nb.to_numpy()[b], e.neighbours.nb_n.to_numpy()[b]
    return {(i, int(nb[i, k])) for i in range(len(cnt)) for k in range(cnt[i])}


@settings(max_examples=20, deadline=None)
@given(
    lx=st.floats(5.0, 12.0), ly=st.floats(5.0, 12.0), frac=st.floats(-0.5, 0.5),
    seed=st.integers(0, 2**31 - 1),
)
def test_grid_equals_brute_force(lx, ly, frac, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform([-lx / 2, -ly / 2], [lx / 2, ly / 2], size=(N, 2))
    # crowd some grains at the sheared edges so that pairs across the image are common
    x[:8, 1] = rng.uniform(ly / 2 - 0.6, ly / 2, 8)
    x[8:16, 1] = rng.uniform(-ly / 2, -ly / 2 + 0.6, 8)
    d = rng.uniform(0.8, 1.2, N)
    offset = frac * lx
    e = make_engine(x, np.zeros((N, 2)), d, (lx, ly), offset=offset, skin=SKIN, capacity=48)
    try:
        check_lists(e, x, d, lx, ly, offset)
    finally:
        give_back(e)


def check_lists(e, x, d, lx, ly, offset):
    expected = brute_force(x, d, lx, ly, offset)
    got = listed(e)
    assert got == expected
    # the engine's lists are sorted by partner index and symmetric
    nb, cnt = e.neighbours.nb.to_numpy()[0], e.neighbours.nb_n.to_numpy()[0]
    for i in range(N):
        assert list(nb[i, : cnt[i]]) == sorted(nb[i, : cnt[i]])
    assert all((j, i) in got for i, j in got)
    # each slot's stored image gives the minimum-image displacement of its pair (in the
    # engine's wrapped positions and offset)
    kk, mm = e.neighbours.nb_k.to_numpy()[0], e.neighbours.nb_m.to_numpy()[0]
    xe, off = e.x.to_numpy()[0], float(e.offset[0])
    for i in range(N):
        for k in range(cnt[i]):
            j = nb[i, k]
            np.testing.assert_allclose(
                geometry.image_displacement(xe[i], xe[j], kk[i, k], mm[i, k], lx, ly, off),
                geometry.displacement(xe[i], xe[j], lx, ly, off)[0], atol=1e-12)
    # the crowded edges put pairs through the Lees-Edwards image into the engine's lists
    assert any(kk[i, k] != 0 for i in range(N) for k in range(cnt[i]))


def test_small_cell_uses_every_cell_once():
    """Boxes under three cells wide fall back to all cells; still no duplicate partners."""
    rng = np.random.default_rng(3)
    lx, ly = 3.5, 3.5
    x = rng.uniform(-1.75, 1.75, size=(N, 2))[:6]
    d = np.full(6, 0.9)
    e = make_engine(x, np.zeros((6, 2)), d, (lx, ly), offset=1.1, skin=SKIN)
    assert listed(e) == brute_force(x, d, lx, ly, 1.1)


@pytest.mark.parametrize("n", [300, 30_000])   # random sequential addition, jittered lattice
def test_initial_grains_are_numbered_in_space_order(n):
    """preparation numbers grains band by band in y, by x within a band (cache locality of the
    force loop): the same disks as without the numbering, only relabelled."""
    from activegran import config, preparation

    cfg = config.load(overrides={"system.particles": n})
    state = preparation.initial_state(cfg)
    x, side = state["x"], state["box"][1]
    band = preparation.BAND * cfg.system.diameter_max
    rows = np.floor((x[:, 1] / side + 0.5) * int(side / band))
    assert np.all(np.diff(rows) >= 0)
    same_row = np.diff(rows) == 0
    assert np.all(np.diff(x[:, 0])[same_row] > 0)
    # a permutation of what the placement drew: same diameters, masses follow their disks
    rng = np.random.default_rng(cfg.system.seed)
    drawn = preparation.draw_diameters(rng, n, cfg.system.diameter_min, cfg.system.diameter_max)
    np.testing.assert_array_equal(np.sort(state["diameter"]), np.sort(drawn))
    np.testing.assert_allclose(state["mass"], cfg.system.density * np.pi * state["diameter"] ** 2 / 4)


def sheared_engine(n=60, seed=5, skin=SKIN, capacity=48):
    """A dense, sheared system of n grains in a small box, crowded at the sheared edges (pairs
    through the Lees-Edwards image), stepped by one thread a system (each pair once)."""
    rng = np.random.default_rng(seed)
    side = np.sqrt(n * 0.95)
    x = rng.uniform(-side / 2, side / 2, size=(n, 2))
    x[:8, 1] = rng.uniform(side / 2 - 0.6, side / 2, 8)
    x[8:16, 1] = rng.uniform(-side / 2, -side / 2 + 0.6, 8)
    e = make_engine(x, rng.normal(0, 0.05, (n, 2)), rng.uniform(0.8, 1.2, n), (side, side),
                    shear_rate=0.05, friction=0.5, offset=0.3 * side, skin=skin,
                    capacity=capacity, restitution=0.5, max_box=(side + 1, side + 1))
    assert e.parallel == "systems"
    return e


@pytest.mark.parametrize("n, skin, capacity", [(60, SKIN, 48),
                                              pytest.param(400, 6.0, 256, marks=pytest.mark.slow)])
def test_mirror_slots_find_each_pair_in_the_partners_row(n, skin, capacity):
    """Each pair is evaluated once, by its lower grain (engine.parallel = systems): its row's
    first slot above the grain and, for each of those, the slot of the pair in the partner's
    row, where the same history is written; also in rows of more than 127 partners (a wide
    skin: slot numbers beyond a byte)."""
    e = sheared_engine(n, skin=skin, capacity=capacity)
    e.advance(200)
    nl = e.neighbours
    nb, cnt = nl.nb.to_numpy()[0], nl.nb_n.to_numpy()[0]
    assert cnt.max() <= capacity and (capacity < 128 or cnt.max() > 128)
    half, mirror, xi = nl.half.to_numpy()[0], nl.mirror_slot.to_numpy()[0], nl.xi.to_numpy()[0]
    assert nl.mirrored.to_numpy()[0] == 1 and nl.rebuilds.to_numpy()[0] > 1
    touching = 0
    for i in range(len(cnt)):
        row = list(nb[i, : cnt[i]])
        assert half[i] == next((k for k, j in enumerate(row) if j > i), cnt[i])
        for k in range(half[i], cnt[i]):
            j, m = nb[i, k], mirror[i, k]
            assert m < cnt[j] and nb[j, m] == i
            assert xi[j, m] == xi[i, k]
            touching += xi[i, k] != 0.0
    assert touching > 10   # histories to compare


def test_restoring_a_state_into_an_engine_that_ran_on_replays_its_steps():
    """A snapshot restored into the same engine after it ran on (its rows and their mirror
    slots have changed since) gives the steps that followed the snapshot, bit for bit."""
    e = sheared_engine()
    e.advance(50)
    state = e.snapshot()
    e.advance(300)
    first = e.snapshot()
    e.advance(300)
    e.restore(state)
    e.advance(300)
    again = e.snapshot()
    assert e.neighbours.rebuilds.to_numpy()[0] > state["rebuilds"][0] + 1
    for key in ("x", "u", "omega", "xi"):
        np.testing.assert_array_equal(again[key], first[key], err_msg=key)


def test_rows_that_fill_grow_and_give_the_steps_of_wide_rows_bit_for_bit():
    """A run begun with rows of 4 slots (dense rows hold 6-9 partners) moves to wider rows
    at its first refresh (an overflow redone) and as the compression fills them
    (activegran.capacity), and its trajectory is that of a run with 32 slots from the start,
    bit for bit; no system fails."""
    from activegran import capacity, config
    from activegran.simulation import Simulation

    def run(slots):
        cfg = config.load(overrides={"system.particles": 120, "preparation.duration": 3.0,
                                     "run.strain": 0.05, "run.transient_strain": 0.01,
                                     "flow.activity": 0.5, "engine.neighbour_capacity": slots})
        sim = Simulation([cfg, cfg.replace(system__seed=2)])
        sim.run()
        e = sim.engine
        assert not sim.failures
        n = e.neighbours.nb_n.to_numpy()
        rows = {k: getattr(e.neighbours, k).to_numpy() for k in ("nb", "xi")}
        used = np.arange(rows["nb"].shape[-1]) < n[..., None]
        return e.neighbours.C, n, {k: np.where(used, v, 0)[..., :n.max()] for k, v in rows.items()}, \
            {k: getattr(e, k).to_numpy() for k in ("x", "u", "omega", "inst")}

    c4, n4, rows4, state4 = run(4)
    c32, n32, rows32, state32 = run(32)
    assert c32 == 32 and c4 in (16, 32) and n4.max() > 0.5 * 4   # it grew, twice at least
    assert n4.max() <= capacity.GROW_AT * c4
    np.testing.assert_array_equal(n4, n32)
    for k in rows4:
        np.testing.assert_array_equal(rows4[k], rows32[k], err_msg=k)
    for k in state4:
        np.testing.assert_array_equal(state4[k], state32[k], err_msg=k)


def test_rows_that_cannot_grow_fail_their_system_with_the_reason(monkeypatch):
    """Rows that overflow and cannot grow (here: no row may be wider than the 4 slots it
    began with) stop the system at the next check, naming the full row and the collapse."""
    from activegran import capacity, config
    from activegran.simulation import Simulation

    monkeypatch.setattr(capacity, "MOST", 4)
    cfg = config.load(overrides={"system.particles": 120, "preparation.duration": 3.0,
                                 "engine.neighbour_capacity": 4})
    sim = Simulation([cfg, cfg.replace(system__seed=2)])
    with pytest.raises(Exception, match="more than 4 listed neighbours.*packing collapsed"):
        sim.prepare()
