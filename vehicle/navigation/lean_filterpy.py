"""filterpy's EKF and UKF without the rest of filterpy (``scipy.stats``): see :func:`lean_filterpy`."""

from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import sys
import types
from pathlib import Path
from typing import Any

#: Where the names this process takes from ``filterpy.kalman`` live
#: (``vehicle.navigation.estimator``'s imports).
_FILTERPY_KALMAN = {"ExtendedKalmanFilter": "EKF", "UnscentedKalmanFilter": "UKF",
                    "MerweScaledSigmaPoints": "sigma_points", "unscented_transform": "unscented_transform"}


def lean_filterpy() -> None:
    """Let this process import filterpy's EKF and UKF without the rest of filterpy.

    ``filterpy/__init__.py`` imports every subpackage, and ``filterpy.stats`` imports ``scipy.stats``
    (a second to import, ~30 MiB of private memory in every vehicle process), all for the
    ``logpdf`` behind the filters' ``log_likelihood`` property, which a vehicle never reads. So
    ``filterpy``, ``filterpy.kalman`` and ``filterpy.stats`` are put in ``sys.modules`` as bare
    packages over filterpy's own directories: their submodules import as usual (the same code,
    the same numbers), ``filterpy.kalman``'s names load from their submodules on first use, and
    anything else (``filterpy.stats.logpdf`` included) from the real module when first asked for.
    A no-op if filterpy is imported already or not installed. ``vehicle.navigation`` calls it at its
    import, before its estimator imports filterpy: every process that navigates (a vehicle, the lab,
    the launcher's warm-up) gets the same lean filterpy, whatever it imported first.
    """
    if "filterpy" in sys.modules:
        return
    spec = importlib.util.find_spec("filterpy")
    if spec is None or not spec.submodule_search_locations:
        return
    root_path = list(spec.submodule_search_locations)

    def package(name: str, path: list[str], attr: Any) -> types.ModuleType:
        mod = types.ModuleType(name)
        mod.__path__ = path
        mod.__package__ = name
        mod.__spec__ = importlib.machinery.ModuleSpec(name, None, is_package=True)
        mod.__spec__.submodule_search_locations = path
        mod.__getattr__ = attr  # type: ignore[method-assign]  # PEP 562
        sys.modules[name] = mod
        return mod

    def root_attr(name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return importlib.import_module(f"filterpy.{name}")

    def stats_attr(name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(importlib.import_module("filterpy.stats.stats"), name)

    def kalman_attr(name: str) -> Any:
        sub = _FILTERPY_KALMAN.get(name)
        if sub is not None:
            value = getattr(importlib.import_module(f"filterpy.kalman.{sub}"), name)
            setattr(kalman, name, value)  # over the submodule of the same name the import bound
            return value
        if name.startswith("__") or kalman.__dict__.get("_lean_all_loaded"):
            raise AttributeError(f"module 'filterpy.kalman' has no attribute {name!r}")
        # Any other filter: filterpy.kalman's own __init__, run in this module once.
        kalman.__dict__["_lean_all_loaded"] = True
        init = Path(kalman.__path__[0]) / "__init__.py"
        exec(compile(init.read_text(), str(init), "exec"), kalman.__dict__)
        return kalman_attr(name)

    def logpdf(*args: Any, **kwargs: Any) -> Any:  # what the filters import at their import
        return stats_attr("logpdf")(*args, **kwargs)

    root = package("filterpy", root_path, root_attr)
    stats = package("filterpy.stats", [f"{p}/stats" for p in root_path], stats_attr)
    stats.logpdf = logpdf  # type: ignore[attr-defined]
    root.stats = stats  # type: ignore[attr-defined]
    kalman = package("filterpy.kalman", [f"{p}/kalman" for p in root_path], kalman_attr)
    root.kalman = kalman  # type: ignore[attr-defined]
