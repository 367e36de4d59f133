"""patchvote.detect: the detector, its command line and its evaluation.

    from detect import Detector, Detection, detect
    from codebook import Codebook
    det = Detector(Codebook.open("out/codebook"))   # descriptor, codebook and object models, loaded once
    found = det(rgb, depth, K)                        # list[Detection], best first
    found = detect(rgb, depth, K, "out/codebook")     # one frame, through a fresh Detector

Conventions: rgb (H, W, 3) uint8; depth (H, W) float32 mm, 0 = none; K (3, 3) float pixels;
a detection's pose maps model to camera, ``x_cam = R @ x_model + t``, t in mm.

* :mod:`detect.pipeline`: :class:`Detector`, :class:`Detection`, :func:`detect` (the names above),
  the presets; its stages in :mod:`detect.sampling`, :mod:`detect.voting`, :mod:`detect.filtering`,
  :mod:`detect.verification`; what is refused at the boundary in :mod:`detect.checks`.
* :mod:`detect.run`: the detection stage over a BOP dataset (``detect run --dataset``), its output
  folder in :mod:`detect.runfolder`; :mod:`detect.oneframe`: the stage on one RGB-D frame given as
  files (``detect run --rgb --depth --K``); pictures of a frame in :mod:`detect.pictures`.
* :mod:`detect.eval`: ADD / ADI scoring under the single and instances protocols (``detect eval``);
  the BOP metrics (VSD, MSSD, MSPD) in :mod:`detect.bop_metrics` and :mod:`detect.bop_score`.
* :mod:`detect.linemod`: the OpenCV LINEMOD baseline on the same views and verification.
* :mod:`detect.demo`: the demo from procedural objects (``detect demo``); :mod:`detect.cli`: the commands.

The names above are imported on first use (``import detect`` alone imports nothing, not torch nor
faiss).
"""

_LAZY = {"Detector": "detect.pipeline", "Detection": "detect.pipeline", "detect": "detect.pipeline"}
__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        import importlib
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'detect' has no attribute {name!r}")


def __dir__() -> list:
    return sorted(set(globals()) | set(_LAZY))
