"""Verlet neighbour lists with a skin, built from a cell grid, under Lees-Edwards shear
(docs/model.md section 4).

One :class:`NeighbourList` serves the B systems of a :class:`~activegran.state.State` (it
reads their positions, diameters and boxes, and writes only its own fields).  What it does in
a step (:mod:`activegran.step`):

* :meth:`decide` (per system, the ``rebuild_decision`` phase): rebuild when the skin may be
  used up: the largest non-affine displacement since the last build, plus the strain and the
  box rescaling acting over the list reach; at a rebuild the cell grid is sized to the box
  (the offset is wrapped back into the cell by :mod:`activegran.cell`);
* :meth:`bin` (per grain, rebuilding systems, the ``wrap_and_bin`` phase once
  :mod:`activegran.cell` has wrapped the grain into the cell): its cell;
* :meth:`build` (per grain, rebuilding systems, in the ``lists_forces_kick`` phase): the
  grain's list from the 3 x 3 cells around it (the rows across the sheared edge looked up at
  the shifted ``x``), sorted by partner index, each slot storing the image ``(k, m)`` of its
  partner, and the tangential history of pairs that stay listed carried over.

Between builds, :meth:`pair` gives ``r_ij`` through the stored image (exactly ``-r_ji`` from
the other side), and :meth:`seen_from` the partner's view of the same pair.  Rows are
symmetric (a pair within reach is listed on both sides); :meth:`mirror` finds, for the pairs
a grain evaluates once (its partners above it), the partner's slot of the pair, where the
history is written too.
"""

import math

import numpy as np
import taichi as ti

from .geometry import taichi_funcs

FLAG_NEIGHBOUR_OVERFLOW = 1
FLAG_CELL_OVERFLOW = 2

# the fields of one slot a listed pair: (B, N, capacity)
ROW_FIELDS = ("nb", "nb_new", "nb_k", "nb_m", "nb_k_new", "nb_m_new", "xi", "xi_new")


def widened(state: dict, capacity: int) -> dict:
    """A snapshot's arrays (``Engine.snapshot``) for lists of ``capacity`` slots a grain, at
    least as many as the snapshot's: the rows' slots past their length are never read, so
    the wider rows give the same steps bit for bit."""
    out = dict(state)
    for name in ROW_FIELDS:
        a = np.asarray(state[name])
        if a.shape[-1] > capacity:
            raise ValueError(f"rows of {a.shape[-1]} slots do not fit a capacity of {capacity}")
        out[name] = np.concatenate(
            [a, np.zeros(a.shape[:-1] + (capacity - a.shape[-1],), a.dtype)], axis=-1)
    return out


@ti.data_oriented
class NeighbourList:
    """Cells, Verlet lists (``capacity`` slots a grain), stored images and tangential
    histories of ``state``'s B x N grains (its per-system fields in the state's per-system
    record)."""

    def __init__(self, state, *, capacity: int, skin: float, max_diameter: float,
                 min_diameter: float, max_box):
        B, N = state.B, state.N
        self.s = state
        per_system = state.per_system
        self.C = int(capacity)
        self.skin = float(skin)
        self.cell_width_min = float(max_diameter + skin)
        # static cell grid: at most cap_x * cap_y cells per system, each with cell_cap slots
        # (rounded up to a multiple of 4 so that similar systems share compiled kernels)
        self.cap_x = 4 * ((max(1, int(max_box[0] / self.cell_width_min)) + 3) // 4)
        self.cap_y = 4 * ((max(1, int(max_box[1] / self.cell_width_min)) + 3) // 4)
        self.cells = self.cap_x * self.cap_y
        w = 1.5 * self.cell_width_min
        self.cell_cap = int(0.907 * (w + min_diameter) ** 2 / (math.pi * min_diameter**2 / 4)) + 4
        for what, size in (("systems x particles x engine.neighbour_capacity", B * N * self.C),
                           ("systems x neighbour cells x cell slots", B * self.cells * self.cell_cap)):
            if size > 2**31 - 1:
                raise ValueError(f"{what} = {size:.3g} is above 2^31 - 1 (Taichi fields have 32-bit "
                                 f"indices): run fewer systems per batch or fewer grains")
        f64, i32, i8, real = ti.f64, ti.i32, ti.i8, state.real
        self.disp = ti.Vector.field(2, real, shape=(B, N))    # since the last build
        # one row per grain: partners, the image of each (r_ij = r_i - r_j - k (offset, L_y)
        # - m (L_x, 0)) and the tangential history; *_new: the row being built
        self.nb = ti.field(i32, shape=(B, N, self.C))
        self.nb_n = ti.field(i32, shape=(B, N))
        self.xi = ti.field(real, shape=(B, N, self.C))
        self.nb_new = ti.field(i32, shape=(B, N, self.C))
        self.nb_k = ti.field(i8, shape=(B, N, self.C))
        self.nb_m = ti.field(i8, shape=(B, N, self.C))
        self.nb_k_new = ti.field(i8, shape=(B, N, self.C))
        self.nb_m_new = ti.field(i8, shape=(B, N, self.C))
        self.xi_new = ti.field(real, shape=(B, N, self.C))
        # derived from the rows (not state: recomputed when missing): the first slot of each
        # row whose partner is above the grain, the slot of the grain in that partner's row,
        # and whether a system's are those of its present rows
        self.half = ti.field(i32, shape=(B, N))
        self.mirror_slot = ti.field(ti.i16, shape=(B, N, self.C))   # capacity <= 1024
        self.mirrored = per_system(i32)
        self.cell_n = ti.field(i32, shape=(B, self.cells))
        self.cell_p = ti.field(i32, shape=(B, self.cells, self.cell_cap))
        self.need_rebuild = per_system(i32)
        self.rebuilds = per_system(ti.i64)
        self.build_strain = per_system(f64)
        self.build_lx = per_system(f64)
        self.build_ly = per_system(f64)
        self.ncx = per_system(i32)
        self.ncy = per_system(i32)
        self.max_disp2 = per_system(f64)    # largest |disp|^2 since the build
        self._geo = taichi_funcs()

    DERIVED = ("half", "mirror_slot", "mirrored")

    def fields(self) -> dict:
        """The lists' state (what a checkpoint keeps), without what :meth:`mirror` derives."""
        from taichi.lang.field import Field

        return {k: v for k, v in vars(self).items()
                if isinstance(v, Field) and k not in self.DERIVED}

    def listed_pairs(self, b: int):
        """System b's listed pairs as numpy arrays ``(i, j, k, m)``: grain i lists grain j
        at the image ``k a_1 + m a_2`` (each pair from both sides)."""
        nb, nn = self.nb.to_numpy()[b], self.nb_n.to_numpy()[b]
        used = np.arange(nb.shape[1])[None, :] < nn[:, None]
        i = np.broadcast_to(np.arange(nb.shape[0])[:, None], nb.shape)[used]
        return (i, nb[used], self.nb_k.to_numpy()[b][used].astype(float),
                self.nb_m.to_numpy()[b][used].astype(float))

    def longest(self) -> np.ndarray:
        """The longest row of each system (the capacity where a row overflowed)."""
        return self.nb_n.to_numpy().max(axis=1)

    def most_listed(self, b: int) -> tuple[int, int]:
        """(grain, count) of system b's grain with the most listed neighbours."""
        counts = self.nb_n.to_numpy()[b]
        return int(np.argmax(counts)), int(counts.max())

    def forget_mirrors(self):
        """The rows were loaded from outside: :meth:`mirror` them again before use."""
        self.mirrored.fill(0)

    @ti.func
    def any_rebuild(self):
        """Whether some system rebuilds its lists this step."""
        r = 0
        for b in range(self.s.B):
            r |= self.need_rebuild[b]
        return r

    @ti.func
    def moved(self, b, i, d):
        """Grain i of system b has moved by d (non-affine) since the last build in total."""
        self.disp[b, i] = d
        d2 = ti.cast(d.norm_sqr(), ti.f64)
        if d2 > self.max_disp2[b]:
            ti.atomic_max(self.max_disp2[b], d2)

    @ti.func
    def decide(self, b, force_rebuild: ti.template()):
        """System b's rebuild decision: skin criterion, grid shape, bin reset (the offset is
        wrapped where this rebuilds: :func:`activegran.cell.decide`)."""
        st = self.s
        self.need_rebuild[b] = 0
        if st.running[b]:
            dmax = self.max_disp2[b]
            # A pair's separation changes by at most the two non-affine displacements
            # plus the affine strain and box rescaling acting over the pair distance
            # (bounded by twice the list reach).
            reach2 = 2.0 * self.cell_width_min
            moved = (
                2.0 * ti.sqrt(dmax)
                + reach2 * ti.abs(st.strain[b] - self.build_strain[b])
                + reach2 * ti.abs(ti.log(st.lx[b] / self.build_lx[b]))
                + reach2 * ti.abs(ti.log(st.ly[b] / self.build_ly[b]))
            )
            if ti.static(force_rebuild) or moved > self.skin:
                self.need_rebuild[b] = 1
                self.mirrored[b] = 0
                self.max_disp2[b] = 0.0
                self.rebuilds[b] = self.rebuilds[b] + 1
                self.build_strain[b] = st.strain[b]
                self.build_lx[b] = st.lx[b]
                self.build_ly[b] = st.ly[b]
                nx = ti.cast(st.lx[b] / self.cell_width_min, ti.i32)
                ny = ti.cast(st.ly[b] / self.cell_width_min, ti.i32)
                self.ncx[b] = ti.max(1, ti.min(self.cap_x, nx))
                self.ncy[b] = ti.max(1, ti.min(self.cap_y, ny))
                for c in range(self.ncx[b] * self.ncy[b]):
                    self.cell_n[b, c] = 0

    @ti.func
    def _cell_of(self, b, r):
        st = self.s
        cx = ti.cast(ti.floor((r[0] / st.lx[b] + 0.5) * self.ncx[b]), ti.i32)
        cy = ti.cast(ti.floor((r[1] / st.ly[b] + 0.5) * self.ncy[b]), ti.i32)
        cx = ti.min(ti.max(cx, 0), self.ncx[b] - 1)
        cy = ti.min(ti.max(cy, 0), self.ncy[b] - 1)
        return cx, cy

    @ti.func
    def bin(self, b, i):
        """Grain i of system b, already wrapped into the cell (:func:`activegran.cell.bin_grain`):
        its cell (slot order is irrelevant: lists get sorted)."""
        st = self.s
        if self.need_rebuild[b]:
            cx, cy = self._cell_of(b, st.x[b, i])
            c = cy * self.ncx[b] + cx
            slot = ti.atomic_add(self.cell_n[b, c], 1)
            if slot < self.cell_cap:
                self.cell_p[b, c, slot] = i
            else:
                ti.atomic_or(st.flags[b], FLAG_CELL_OVERFLOW)
            self.disp[b, i] = ti.Vector([0.0, 0.0])

    @ti.func
    def _consider(self, b, i, j):
        """Insert j into i's new list if within (d_i + d_j)/2 + skin, keeping it sorted."""
        st = self.s
        if j != i:
            ri, rj = st.x[b, i], st.x[b, j]
            dr, k = self._geo.displacement(ri, rj, st.lx[b], st.ly[b], st.offset[b])
            reach = 0.5 * (st.diameter[b, i] + st.diameter[b, j]) + self.skin
            if dr.norm_sqr() < reach * reach:
                n = self.nb_n[b, i]
                if n < self.C:
                    m = ti.round((ri[0] - rj[0] - k * st.offset[b] - dr[0]) / st.lx[b])
                    pos = n
                    while pos > 0 and self.nb_new[b, i, pos - 1] > j:
                        self.nb_new[b, i, pos] = self.nb_new[b, i, pos - 1]
                        self.nb_k_new[b, i, pos] = self.nb_k_new[b, i, pos - 1]
                        self.nb_m_new[b, i, pos] = self.nb_m_new[b, i, pos - 1]
                        pos -= 1
                    self.nb_new[b, i, pos] = j
                    self.nb_k_new[b, i, pos] = ti.cast(k, ti.i8)
                    self.nb_m_new[b, i, pos] = ti.cast(m, ti.i8)
                    self.nb_n[b, i] = n + 1
                else:
                    ti.atomic_or(st.flags[b], FLAG_NEIGHBOUR_OVERFLOW)

    @ti.func
    def pair(self, b, i, k, ri, box):
        """Partner j of slot k of grain i, r_ij through the stored image, and the image row;
        ``box``: :meth:`box` of system b."""
        st = self.s
        j = self.nb[b, i, k]
        kk = ti.cast(self.nb_k[b, i, k], ti.f64)
        mm = ti.cast(self.nb_m[b, i, k], ti.f64)
        dr = self._geo.image_displacement(ri, st.x[b, j], kk, mm, box[0], box[1], box[2])
        return j, ti.cast(dr, st.real), ti.cast(kk, st.real)

    @ti.func
    def mirror(self, b):
        """For each row of system b the first slot whose partner is above the grain, and for
        each such slot the slot of the grain in its partner's row (lists are symmetric: a
        pair within reach is listed on both sides)."""
        for i in range(self.s.N):
            n = self.nb_n[b, i]
            h = n
            for k in range(n):   # rows are sorted by partner
                if h == n and self.nb[b, i, k] > i:
                    h = k
            self.half[b, i] = h
            for k in range(h, n):
                j = self.nb[b, i, k]
                at = 0
                for q in range(self.nb_n[b, j]):
                    if self.nb[b, j, q] == i:
                        at = q
                self.mirror_slot[b, i, k] = ti.cast(at, ti.i16)
        self.mirrored[b] = 1

    @ti.func
    def seen_from(self, b, i, k, box):
        """r_j - r_i of the partner j of slot k of grain i, through the image of i that j's
        row stores (the negated one): the number :meth:`pair` gives for j's slot of i."""
        st = self.s
        j = self.nb[b, i, k]
        kk = -ti.cast(self.nb_k[b, i, k], ti.f64)
        mm = -ti.cast(self.nb_m[b, i, k], ti.f64)
        dr = self._geo.image_displacement(st.x[b, j], st.x[b, i], kk, mm, box[0], box[1], box[2])
        return ti.cast(dr, st.real)

    @ti.func
    def build(self, b, i):
        """The list build of grain i: its Verlet list from the cells, history carried over."""
        st = self.s
        if self.need_rebuild[b]:
            old_n = self.nb_n[b, i]
            self.nb_n[b, i] = 0
            ncx, ncy = self.ncx[b], self.ncy[b]
            lx, off = st.lx[b], st.offset[b]
            ri = st.x[b, i]
            cwx = lx / ncx
            _, cy = self._cell_of(b, ri)
            reach = self.cell_width_min
            small = ncx < 3 or ncy < 3   # small cell: every cell once (the minimum image
            rows = 3                     # picks the image); otherwise the 3 rows around i
            if small:
                rows = ncy
            for r in range(rows):
                row = r
                c_lo, c_hi = 0, ncx - 1
                if not small:
                    row = cy + r - 1
                    xq = ri[0]
                    if row < 0:  # partners at the top, seen through the image below
                        row += ncy
                        xq += off
                    elif row >= ncy:  # partners at the bottom, seen through the image above
                        row -= ncy
                        xq -= off
                    c_lo = ti.cast(ti.floor((xq - reach + 0.5 * lx) / cwx), ti.i32)
                    c_hi = ti.cast(ti.floor((xq + reach + 0.5 * lx) / cwx), ti.i32)
                for cc in range(c_lo, c_hi + 1):
                    col = cc % ncx
                    if col < 0:
                        col += ncx
                    c = row * ncx + col
                    for s in range(ti.min(self.cell_n[b, c], self.cell_cap)):
                        self._consider(b, i, self.cell_p[b, c, s])
            # carry the tangential history of pairs that stay listed
            for k in range(self.nb_n[b, i]):
                j = self.nb_new[b, i, k]
                h = 0.0
                for m in range(old_n):
                    if self.nb[b, i, m] == j:
                        h = self.xi[b, i, m]
                self.xi_new[b, i, k] = h
            for k in range(self.nb_n[b, i]):
                self.nb[b, i, k] = self.nb_new[b, i, k]
                self.nb_k[b, i, k] = self.nb_k_new[b, i, k]
                self.nb_m[b, i, k] = self.nb_m_new[b, i, k]
                self.xi[b, i, k] = self.xi_new[b, i, k]
