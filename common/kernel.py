"""The one way Shoal compiles a hot loop: :func:`kernel`, numba's nopython mode with numpy's semantics.

The control loop runs on arrays of a few rows (4 vehicles, 5 DOFs), where a numpy call costs more in
dispatch than in arithmetic. The issues' real-time-factor goals (1000 in the lab) leave about 100 us
per control tick for the whole fleet, so the per-tick maths is compiled. Kernels are plain functions of
arrays and floats, still readable as numpy; ``NUMBA_DISABLE_JIT=1`` runs them as Python (where a
division by zero raises instead of giving inf or NaN).

``error_model="numpy"`` makes a division by zero give inf/NaN as numpy does, instead of raising;
``cache=True`` keeps the machine code beside the source, so only the first process compiles.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import ParamSpec, TypeVar

import numba

P = ParamSpec("P")
R = TypeVar("R")


def kernel(fn: Callable[P, R]) -> Callable[P, R]:
    """Compile ``fn`` with numba (nopython, cached, numpy error model), keeping its signature for mypy."""
    return numba.njit(cache=True, error_model="numpy")(fn)  # type: ignore[no-any-return]


def stage(fn: Callable[P, R]) -> Callable[P, R]:
    """:func:`kernel`, inlined into the kernel that calls it (numba's ``inline="always"``).

    For the stages of a larger kernel (the control law's): a call between two kernels stays a call
    in the machine code, and the law's stages as calls cost a quarter of its time again (measured:
    ~18 us against ~14 us for four vehicles).
    """
    return numba.njit(cache=True, error_model="numpy", inline="always")(fn)  # type: ignore[no-any-return]


# The fleet launcher compiles every kernel once before it starts its children, so that they load the
# machine code instead of all compiling at once on two cores. Loading the cache there still costs
# its imports and a second or so; a stamp beside numba's cache says whether it is worth doing.
_KERNEL_PACKAGES = ("common", "sim", "vehicle")


def _stamp_path() -> Path:
    cache_dir = os.environ.get("NUMBA_CACHE_DIR")
    return (Path(cache_dir) if cache_dir else Path(__file__).parent / "__pycache__") / "shoal-kernels.stamp"


def _sources_digest() -> str:
    """numba's and Python's versions and the size and mtime of every source file of the kernels'
    packages: what numba's own cache index is keyed on, and a little more."""
    h = hashlib.sha256(f"{numba.__version__} {sys.version}".encode())
    root = Path(__file__).resolve().parent.parent
    for package in _KERNEL_PACKAGES:
        for source in sorted((root / package).rglob("*.py")):  # the sub-packages too (vehicle/guidance)
            st = source.stat()
            h.update(f"{source.relative_to(root)} {st.st_size} {st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def kernels_compiled() -> bool:
    """Whether :func:`mark_kernels_compiled` was called since the kernels' sources last changed."""
    try:
        return _stamp_path().read_text() == _sources_digest()
    except OSError:
        return False


def mark_kernels_compiled() -> None:
    """Record that every kernel is in numba's cache (silently skipped where it cannot be written)."""
    with contextlib.suppress(OSError):
        path = _stamp_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(_sources_digest())
