"""Rheology analysis of sweep summaries (docs/model.md section 7): fits, constant-volume view, report.

Plain numpy/scipy/matplotlib on the sweep index (one row per ``(I, A)`` point); it
imports without Taichi. Analysis objects follow the freud shape: parameters
in ``__init__``, data in ``compute(...)`` which returns ``self``, results as read-only
properties, ``plot()`` importing matplotlib lazily.
"""

import importlib

_WHERE = {
    'ConstantVolume': 'activegran.analysis.constant_volume',
    'FluidityLimit': 'activegran.analysis.constant_volume',
    'maximal_fluidity': 'activegran.analysis.constant_volume',
    'pool_monotone': 'activegran.analysis.constant_volume',
    'FitResult': 'activegran.analysis.fits',
    'IsostaticityCrossing': 'activegran.analysis.fits',
    'NewtonianRegime': 'activegran.analysis.fits',
    'NormalStressDifference': 'activegran.analysis.fits',
    'RheologyFits': 'activegran.analysis.fits',
    'RigidityTransition': 'activegran.analysis.fits',
    'by_activity': 'activegran.analysis.fits',
    'by_inertial_number': 'activegran.analysis.fits',
    'fit_line': 'activegran.analysis.fits',
    'fit_mu_of_i': 'activegran.analysis.fits',
    'fit_phi_of_i': 'activegran.analysis.fits',
    'line_root': 'activegran.analysis.fits',
    'mu_of_i': 'activegran.analysis.fits',
    'phi_of_i': 'activegran.analysis.fits',
    'quasi_static': 'activegran.analysis.fits',
    'sign_changes': 'activegran.analysis.fits',
    'REQUIRED_COLUMNS': 'activegran.analysis.report',
    'Report': 'activegran.analysis.report',
    'analyze': 'activegran.analysis.report',
    'load_index': 'activegran.analysis.report',
    'make_report': 'activegran.analysis.report',
}


def __getattr__(name):
    """The public names, each imported from its module on first use (PEP 562): importing
    ``activegran.analysis.cli`` (the argument parser) loads neither scipy nor matplotlib."""
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_WHERE)
