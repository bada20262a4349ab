"""The numpy array types every package annotates with, named once.

The state vectors, gains, polytope vertices, records and LMI matrices of the project are float64
arrays, the modes and counts int64 and the flags bool; these aliases are what annotations say.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

FloatArray: TypeAlias = NDArray[np.float64]
"""An array of float64 (states, gains, matrices, records)."""
IntArray: TypeAlias = NDArray[np.int64]
"""An array of int64 (modes, counts, indices)."""
BoolArray: TypeAlias = NDArray[np.bool_]
"""An array of bool (flags per step or per run)."""

__all__ = ["BoolArray", "FloatArray", "IntArray"]
