"""Milliseconds per named sub-step of one frame's detection (``info['profile']``,
:data:`detect.pipeline.PROFILE`)."""
from __future__ import annotations

import time
from contextlib import contextmanager


class Stopwatch:
    """Milliseconds per named sub-step of a frame, summed over its uses: ``with sw("icp"): ...``;
    ``sw.ms`` {name: float ms}."""

    def __init__(self):
        self.ms: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.ms[name] = self.ms.get(name, 0.0) + 1000 * (time.perf_counter() - t)
