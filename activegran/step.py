"""The order of a velocity-Verlet step, written once.

Every way of running a step reads :data:`STEP`: the ``systems`` form (one thread takes a
system through every phase), the ``grains`` form on the CPU (the threads take each phase
together, with a gate between phases: :func:`stages`), the ``grains`` form on CUDA (each phase
a loop over every grain), the forces at the present state (:meth:`Engine.refresh`, the phases
that do not move the grains) and ``scripts/profile_step.py`` (each phase timed alone).  What
each phase does is in the part that owns it (:class:`activegran.engine.Engine` names them):

1. ``controls`` (per system, :class:`activegran.control.Controls`): locostat correction from
   the last step's centre-of-mass velocity; barostat box rate from the last step's stress;
   new box lengths, Lees-Edwards offset (rate ``gamma_dot * L_y(t)``), strain and time;
   active-force amplitude
2. ``kick_drift`` (per grain, :class:`activegran.integrator.Integrator`): first half kick,
   drift, the axis turned, affine rescale with the box; non-affine displacement since the
   last list build
3. ``rebuild_decision`` (per system, :func:`activegran.cell.decide`): the skin criterion; in
   a system that rebuilds, the offset wrapped back into the cell
4. ``wrap_and_bin`` (per grain, systems that rebuild: :func:`activegran.cell.bin_grain`):
   Lees-Edwards wrap (position shift and velocity jump), then the cell grid
5. ``lists_forces_kick`` (per block of grains, :class:`activegran.forces.Forces`): in systems
   that rebuild, the grains' Verlet rows; contact and active forces, the second half kick,
   the block's partial sums
6. ``totals`` (per system, :class:`activegran.observation.Observation`): the partial sums
   totalled in a fixed order, the instantaneous observables and their running sums.
"""

from dataclasses import dataclass

SYSTEM, GRAIN, BLOCK = "system", "grain", "block"


@dataclass(frozen=True)
class Phase:
    """A phase of the step: ``name``; ``over``: what one call of it takes (one system, one
    grain or one block of grains of a system); ``rebuild_only``: it does work only in the
    systems that rebuild their lists this step (a launch may skip it where none does);
    ``moves``: it moves the grains or the box (the forces at the present state leave it out)."""

    name: str
    over: str
    rebuild_only: bool = False
    moves: bool = False

    @property
    def serial(self) -> bool:
        return self.over == SYSTEM


STEP = (
    Phase("controls", SYSTEM, moves=True),
    Phase("kick_drift", GRAIN, moves=True),
    Phase("rebuild_decision", SYSTEM),
    Phase("wrap_and_bin", GRAIN, rebuild_only=True),
    Phase("lists_forces_kick", BLOCK),
    Phase("totals", SYSTEM),
)


@dataclass(frozen=True)
class Stage:
    """A per-grain phase of the gated form and the per-system phases (``after``) run at the
    gate behind it; ``last``: the step's last per-grain phase (behind it the gate runs the
    end of this step and the beginning of the next)."""

    phase: Phase
    after: tuple
    last: bool


def stages(step=STEP):
    """The step as the gated ``grains`` form runs it: ``(head, stages, tail)``.  ``head``: the
    per-system phases before the first per-grain one; ``stages``: a :class:`Stage` for each
    per-grain phase; ``tail``: the per-system phases after the last per-grain phase (in a
    launch of many steps the gate behind the last stage runs ``tail`` then ``head``)."""
    head, out = [], []
    for p in step:
        if p.serial:
            (out[-1][1] if out else head).append(p)
        else:
            out.append((p, []))
    for p, after in out:
        if p.rebuild_only and (after or p is out[-1][0]):
            raise ValueError(f"phase {p.name} works only where lists are rebuilt, so a launch "
                             f"skips it and its gate: a per-grain phase must follow it")
    last = len(out) - 1
    return (tuple(head),
            tuple(Stage(p, tuple(a) if n < last else (), n == last) for n, (p, a) in enumerate(out)),
            tuple(out[-1][1]))
