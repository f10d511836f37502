"""Array aliases used in signatures and docstrings."""

from numpy.typing import NDArray
import numpy as np

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
