"""Rheology fits of the steady-state summaries (docs/model.md section 7).

The input is the sweep index: a mapping of column name to a 1-D numpy array, one
row per simulated ``(I, A)`` point (see :func:`activegran.analysis.report.load_index`).

Every fit follows the convention written in :mod:`~activegran.analysis.fitting`.

Each concept lives in its own module; this one re-exports them under their old names:
:mod:`~activegran.analysis.fitting` (:class:`FitResult`, linear least squares),
:mod:`~activegran.analysis.tables` (series of the index),
:mod:`~activegran.analysis.plotting` (plot helpers),
:mod:`~activegran.analysis.rheology` (``mu(I)``, ``phi(I)``),
:mod:`~activegran.analysis.rigidity` (``A_t``),
:mod:`~activegran.analysis.newtonian` (``mu ~ a I``),
:mod:`~activegran.analysis.normal_stress` (``delta_sigma``),
:mod:`~activegran.analysis.isostaticity` (``delta_Z = 0``).

Pure numpy/scipy: no Taichi here (analysis works on plain numpy tables).
"""

from activegran.analysis.fitting import FitResult, fit_line, json_number, line_root, sign_changes
from activegran.analysis.isostaticity import IsostaticityCrossing, extrapolate_delta_z
from activegran.analysis.newtonian import NewtonianRegime
from activegran.analysis.normal_stress import NormalStressDifference
from activegran.analysis.plotting import (
    axes_or_new,
    colour_scale,
    error_bars,
    format_pm,
    legend,
    note_on_axes,
)
from activegran.analysis.rheology import MU_NAMES, RheologyFits, fit_mu_of_i, fit_phi_of_i, mu_of_i, phi_of_i
from activegran.analysis.rigidity import RigidityTransition
from activegran.analysis.tables import Table, by_activity, by_inertial_number, column, quasi_static

__all__ = [
    "MU_NAMES",
    "FitResult",
    "IsostaticityCrossing",
    "NewtonianRegime",
    "NormalStressDifference",
    "RheologyFits",
    "RigidityTransition",
    "Table",
    "axes_or_new",
    "by_activity",
    "by_inertial_number",
    "colour_scale",
    "column",
    "error_bars",
    "extrapolate_delta_z",
    "fit_line",
    "fit_mu_of_i",
    "fit_phi_of_i",
    "format_pm",
    "json_number",
    "legend",
    "line_root",
    "mu_of_i",
    "note_on_axes",
    "phi_of_i",
    "quasi_static",
    "sign_changes",
]
