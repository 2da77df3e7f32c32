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

from collections.abc import Callable
from typing import ParamSpec, TypeVar

import numba

P = ParamSpec("P")
R = TypeVar("R")


def kernel(fn: Callable[P, R]) -> Callable[P, R]:
    """Compile ``fn`` with numba (nopython, cached, numpy error model), keeping its signature for mypy."""
    return numba.njit(cache=True, error_model="numpy")(fn)  # type: ignore[no-any-return]
