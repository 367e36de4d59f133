"""A test helper shared by the render tests: how far apart two RGB images stored as half floats are."""
from __future__ import annotations

import numpy as np


def half_steps(a, b):
    """Per-value distance in half-float steps between two float32 arrays holding half values (>= 0)."""
    return np.abs(a.astype(np.float16).view(np.int16).astype(np.int64) - b.astype(np.float16).view(np.int16))
