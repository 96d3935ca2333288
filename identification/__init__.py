"""Identification of the platform model (paper section 2): CMTPDE, RLS, NNLS, parameter files.

    from identification import identify
    model = identify("sine_1hz.csv", "sweep_1_100hz.csv")
    model.write("params.toml")          # identification/params.py: the parameter file

Imports are lazy (PEP 562) so that `pmp --help` does not load numba.
"""
import importlib

_EXPORTS = {
    "cmtpde": "cmtpde", "CMTPDESolver": "cmtpde",
    "BoucWenFitness": "fitness", "InverseBoucWenFitness": "fitness",
    "ARXRLS": "rls", "frequency_response_error": "rls",
    "RBWIdentification": "fit", "identify": "fit", "load_parameters": "fit",
    "fit_bouc_wen": "fit", "fit_inverse_bouc_wen": "fit", "fit_prandtl_ishlinskii": "fit",
    "fit_quality": "fit", "BW_BOUNDS": "fit", "IBW_BOUNDS": "fit",
    "fmu_parameters": "params", "format_validation": "report", "summary": "report",
    "Recording": "data", "load_recording": "data",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return __all__
