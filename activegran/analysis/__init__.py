"""Rheology analysis of sweep summaries (docs/model.md section 7): fits, constant-volume view, report.

Plain numpy/scipy/matplotlib on the sweep index (one row per ``(I, A)`` point); it
imports without Taichi (STYLE). Analysis objects follow the freud shape: parameters
in ``__init__``, data in ``compute(...)`` which returns ``self``, results as read-only
properties, ``plot()`` importing matplotlib lazily.
"""

from activegran.analysis.constant_volume import (
    ConstantVolume,
    FluidityLimit,
    maximal_fluidity,
    pool_monotone,
)
from activegran.analysis.fits import (
    FitResult,
    IsostaticityCrossing,
    NewtonianRegime,
    NormalStressDifference,
    RheologyFits,
    RigidityTransition,
    by_activity,
    by_inertial_number,
    fit_line,
    fit_mu_of_i,
    fit_phi_of_i,
    line_root,
    mu_of_i,
    phi_of_i,
    quasi_static,
    sign_changes,
)
from activegran.analysis.report import (
    REQUIRED_COLUMNS,
    Report,
    analyze,
    load_index,
    make_report,
)

__all__ = [
    "REQUIRED_COLUMNS",
    "ConstantVolume",
    "FitResult",
    "FluidityLimit",
    "IsostaticityCrossing",
    "NewtonianRegime",
    "NormalStressDifference",
    "Report",
    "RheologyFits",
    "RigidityTransition",
    "analyze",
    "by_activity",
    "by_inertial_number",
    "fit_line",
    "fit_mu_of_i",
    "fit_phi_of_i",
    "line_root",
    "load_index",
    "make_report",
    "maximal_fluidity",
    "mu_of_i",
    "phi_of_i",
    "pool_monotone",
    "quasi_static",
    "sign_changes",
]
