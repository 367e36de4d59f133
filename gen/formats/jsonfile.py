"""Reading JSON that may be damaged or hostile: one parse and one number test for every reader.
Standard library only (Blender-safe)."""
from __future__ import annotations

import json
import math


def parse_json(data):
    """The JSON value of ``data`` (bytes or str). Anything that is not JSON raises ValueError with
    what is wrong: bytes that are not UTF-8, a syntax error, a number of over 4,300 digits (Python's
    limit) and arrays or objects nested too deep (json's RecursionError), so a reader catches one type."""
    try:
        return json.loads(data)
    except RecursionError:
        raise ValueError("arrays or objects nested too deep") from None


def finite_number(x) -> bool:
    """Whether ``x`` (a parsed JSON value) is a number, not a bool, finite as a float64 (NaN and
    infinity are not, nor an integer too large for a float64, such as one of 400 digits)."""
    if not isinstance(x, (int, float)) or isinstance(x, bool):
        return False
    try:
        return math.isfinite(x)
    except OverflowError:
        return False
