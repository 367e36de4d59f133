"""``detect run --executor ray``: frames detected on Ray workers give the local run's results, and a
run resumes with either executor (:mod:`detect.cluster`)."""
import csv
import io
import json
import os
import sys

import pytest

from detect import cluster
from detect import run as stage
from detect import runfolder as rf
from gen.errors import ConfError


@pytest.fixture(scope="module")
def three_frames(builtin_frame, tmp_path_factory):
    """A BOP dataset of three generated 'occlusion' frames of the built-in objects (seeded)."""
    from gen import scenes
    root = tmp_path_factory.mktemp("three_frames")
    scenes.main(scenes.resolve(preset="occlusion", frames=3, samples=4, seed=5), builtin_frame["models"], root / "ds",
                log=io.StringIO())
    return root / "ds"


def _rows(csv_path):
    """results.csv's rows without the time column (the seconds a frame took differ from run to run)."""
    with open(csv_path) as fh:
        return sorted(tuple(v for k, v in r.items() if k != "time") for r in csv.DictReader(fh))


def _dies_once(marker):
    """A worker class whose process exits in the middle of its first frame (marker: the file it
    leaves, so that the restarted worker lives)."""
    class DiesOnce(cluster.FrameWorker):
        def detect(self, *job):
            if not marker.exists():
                marker.write_text(str(os.getpid()))
                os._exit(1)
            return super().detect(*job)
    return DiesOnce


@pytest.mark.slow
def test_frames_on_ray_workers_give_the_local_results_and_resume(builtin_frame, three_frames, tmp_path,
                                                                  ray_available, monkeypatch):
    inputs = {"dataset": str(three_frames), "codebook": str(builtin_frame["codebook"])}
    local = stage.main({}, inputs, tmp_path / "local", pictures=False, log=io.StringIO())
    log = io.StringIO()
    on_ray = stage.main({}, inputs, tmp_path / "ray", pictures=False, log=log, executor="ray", workers=2)
    assert "3 frames on 2 Ray workers x " in log.getvalue()
    assert _rows(on_ray) and _rows(on_ray) == _rows(local)
    for im in range(3):   # every frame's record: the same hypotheses and detections
        a = rf.read_frame_record(rf.frame_path(tmp_path / "local", "test", 0, im))
        b = rf.read_frame_record(rf.frame_path(tmp_path / "ray", "test", 0, im))
        assert json.dumps(a["detections"]) == json.dumps(b["detections"]), im
        assert json.dumps(a["hypotheses"]) == json.dumps(b["hypotheses"]), im
    # a frame's record lost: the same command detects that frame only, on Ray; its worker dies in the
    # middle of it the first time, is restarted and detects it again, and the record is written once
    rf.frame_path(tmp_path / "ray", "test", 0, 1).unlink()
    import ray.cloudpickle
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])   # the dying worker's class, to the workers
    monkeypatch.setattr(cluster, "FrameWorker", _dies_once(tmp_path / "died"))
    log = io.StringIO()
    stage.main({}, inputs, tmp_path / "ray", pictures=False, log=log, executor="ray", workers=2)
    assert (tmp_path / "died").is_file(), "the worker did not die"
    assert "1 frames on 1 Ray workers" in log.getvalue() and log.getvalue().count("detect: [") == 1
    assert _rows(on_ray) == _rows(local)
    # and the run resumes here, with nothing detected again
    log = io.StringIO()
    stage.main({}, inputs, tmp_path / "ray", pictures=False, log=log)
    assert "detect: [" not in log.getvalue() and _rows(on_ray) == _rows(local)


def test_bad_executor_settings_are_refused_before_anything_is_written(builtin_frame, tmp_path):
    inputs = {"dataset": str(builtin_frame["dataset"]), "codebook": str(builtin_frame["codebook"])}
    with pytest.raises(ConfError, match=r"--executor 'spark': expected 'local' or 'ray'"):
        stage.main({}, inputs, tmp_path / "a", pictures=False, executor="spark")
    with pytest.raises(ConfError, match=r"--workers -1: expected a non-negative integer"):
        stage.main({}, inputs, tmp_path / "b", pictures=False, executor="ray", workers=-1)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    assert cluster.check(1, 0)[0] == 1 and cluster.check(3, 2) == (3, 2)


def test_two_runs_writing_one_output_folder_the_second_is_refused(builtin_frame, tmp_path):
    """A run folder held by another live writer (pid 1 here; the lock is the sibling ``<out>.lock``)
    refuses a second run, on Ray as here, before any worker starts and with nothing written."""
    import socket
    from gen.errors import OutputError
    out = tmp_path / "run"
    (tmp_path / "run.lock").write_text(json.dumps({"pid": 1, "host": socket.gethostname(),
                                                   "started": "2026-01-01T00:00:00Z", "what": "detect"}))
    inputs = {"dataset": str(builtin_frame["dataset"]), "codebook": str(builtin_frame["codebook"])}
    for executor in ("local", "ray"):
        with pytest.raises(OutputError, match=r"another writer is at work \(process 1 .*detect"):
            stage.main({}, inputs, out, pictures=False, log=io.StringIO(), executor=executor)
    assert not out.exists()
