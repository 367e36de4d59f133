"""Detection across Ray workers: ``detect run --executor ray [--address A] [--workers N]``.

Each worker is a Ray actor that loads the detector (descriptor, codebook, index, object models)
once and then detects the frames it is given, one call a frame; the driver (:func:`detect.run.run_frames`)
stays the only writer of the run folder: it writes each frame's record as it comes back, prints
the progress and, at the end, the results CSVs from the records in frame order. So the results are
those of a local run whatever the order the frames finish in (every frame's detection is
deterministic; the time a frame took is the only column that differs, as between two local runs).

A worker that dies (its process killed, its machine lost) is restarted by Ray, loads the detector
again and detects the frame it had again (``max_restarts``, ``max_task_retries``): the frame's record
is written once. Resuming is the run folder's own (:mod:`detect.run`): frames with a record are not
sent again.

What the workers need: the codebook, the dataset and the run folder at the same paths (a local
instance, or a cluster with a shared file system); a worker writes its frames' pictures into the run
folder itself. Threads: each worker takes ``threads`` CPUs of Ray's (the machine's cores over the
workers by default) and uses as many for torch, faiss and the verification kernels.
"""
from __future__ import annotations

import io
import sys
from pathlib import Path

RETRIES = 2       # restarts of a dead worker, and retries of the frame it had


def check(workers, threads=0) -> tuple[int, int]:
    """(workers, threads each): workers 0 = one per core, at most
    :data:`codebook.executors.MAX_WORKERS` (each holds the whole codebook); threads 0 = the cores
    shared out (:func:`codebook.executors.share_cores`). ConfError naming the flag and value otherwise."""
    from codebook.executors import share_cores
    return share_cores(workers, threads, flags=True)


class FrameWorker:
    """One worker's detector (made a Ray actor by :func:`run`). spec: {'codebook', 'descriptor',
    'conf'} as :class:`detect.pipeline.Detector` takes them."""

    def __init__(self, spec: dict, threads: int):
        import faiss
        import torch

        from . import pipeline

        torch.set_num_threads(int(threads))
        faiss.omp_set_num_threads(int(threads))
        conf = dict(spec["conf"])   # the verification's threads change no result (a test): the worker's share
        conf["verification"] = dict(conf.get("verification") or {}, threads=int(threads))
        self.det = pipeline.Detector(spec["codebook"], spec.get("descriptor"), conf=conf)
        self.scenes: dict = {}

    def detect(self, scene_dir: str, split: str, sid: int, im: int, objs, output: str, pictures: bool):
        """(record, what the detection printed) of one frame, as :func:`detect.framejob.detect_frame` makes it."""
        from gen.formats.bopscene import BopScene

        from .framejob import detect_frame

        sc = self.scenes.get(scene_dir)
        if sc is None:
            sc = self.scenes[scene_dir] = BopScene(scene_dir)
        said = io.StringIO()
        rec = detect_frame(self.det, sc, split, sid, im, objs, Path(output), pictures, said)
        return rec, said.getvalue()


def run(spec: dict, todo: list, output: Path, pictures: bool, address=None, workers: int = 0, log=None):
    """Detect the frames ``todo`` [(sc, split, scene_id, im_id, objects)] on Ray workers; yields
    (record, printed text) as each frame finishes (completion order). Starts a local Ray instance
    without ``address`` and stops what it started when done."""
    log = sys.stderr if log is None else log
    from codebook.executors import ray_session

    n, threads = check(workers)
    n = min(n, max(1, len(todo)))   # no idle worker holding a codebook, given or not
    with ray_session(address, log) as ray:
        from ray.util import ActorPool

        actor = ray.remote(num_cpus=threads, max_restarts=RETRIES, max_task_retries=RETRIES)(FrameWorker)
        pool = ActorPool([actor.remote(spec, threads) for _ in range(n)])
        print(f"detect: {len(todo)} frames on {n} Ray workers x {threads} threads", file=log, flush=True)
        jobs = [(str(sc.dir), split, sid, im, objs, str(output), pictures) for sc, split, sid, im, objs in todo]
        yield from pool.map_unordered(lambda a, job: a.detect.remote(*job), jobs)
