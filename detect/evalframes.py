"""Which frames and scenes a results CSV is scored on (shared by :mod:`detect.eval` and
:mod:`detect.bop_score`).

A CSV written by ``detect run`` belongs to one split of its run: the run's ``conf.json`` names the
split and its scene folders and its frame records list every frame the run processed, those it
could not read included (:mod:`detect.runfolder`). Frames are keyed (scene_id, im_id) within that
split; a dataset root with two splits holding the same scene id is refused for a CSV of no run.
"""
from __future__ import annotations

from pathlib import Path

from gen.errors import FormatError


def run_of(results) -> dict | None:
    """The detection run a results CSV belongs to: {'split', 'scenes' [folders], 'frames'
    {(scene_id, im_id): status}} from the run's ``conf.json`` and frame records beside the CSV
    (:mod:`detect.runfolder`; FormatError naming a corrupt frame record); None for a CSV that no
    run record names."""
    from .runfolder import read_frame_record, read_run_record

    folder, name = Path(results).resolve().parent, Path(results).name
    rec = read_run_record(folder)
    splits = rec.get("splits") if rec is not None else None
    if not isinstance(splits, dict):
        return None
    split = next((k for k, v in splits.items() if isinstance(v, dict) and v.get("results") == name), None)
    if split is None:
        return None
    scenes = splits[split].get("scenes")
    fdir = folder / "frames" / split
    frames = {}
    for f in sorted(fdir.glob("*_*.json")) if fdir.is_dir() else ():
        fr = read_frame_record(f)
        if fr["split"] != split:
            raise FormatError(f"{f}: a frame record of split {fr['split']!r} among those of split {split!r}; run "
                              f"the detection again")
        frames[(fr["scene_id"], fr["im_id"])] = fr["status"]
    return {"split": split, "scenes": [str(x) for x in scenes] if isinstance(scenes, list) else [], "frames": frames}


def dataset_scenes(dataset, run: dict | None = None) -> dict:
    """{scene_id: folder} of the scenes of ``dataset`` that ``run``'s results are scored on (its
    recorded scene folders, else the scenes of its split below ``dataset``), every scene without a
    run; two scenes of one id are refused (:func:`gen.formats.bopscene.scenes_by_id`)."""
    from gen.formats.bopscene import scenes_by_id

    if run is not None:
        rec = {str(Path(p).resolve()) for p in run["scenes"]}
        sel = scenes_by_id(dataset, keep=lambda s: str(s.resolve()) in rec)
        if not sel and run["split"]:
            sel = scenes_by_id(dataset, split=run["split"])
        if sel:
            return sel
    return scenes_by_id(dataset)


def evaluated_frames(results, rows: list[dict], gt: dict, run: dict | None = None) -> dict:
    """The part of ``gt`` a run's results are scored on: the frames the run processed (its frame
    records of the CSV's split, :func:`run_of`, missing and unreadable frames included: a frame
    without detections has no row), else (a CSV of no recorded run) the frame files of a frames/
    folder beside the CSV (as older runs, without frame records, wrote them), else every frame of the scenes the
    rows name."""
    run = run_of(results) if run is None else run
    if run is not None:
        return {k: v for k, v in gt.items() if k in run["frames"]}
    run_frames = Path(results).resolve().parent / "frames"
    frames = set()
    for f in run_frames.glob("*_*.json") if run_frames.is_dir() else ():     # an older run, without frame records
        try:
            frames.add(tuple(int(x) for x in f.stem.split("_")))
        except ValueError:
            continue
    if frames:
        return {k: v for k, v in gt.items() if k in frames}
    scenes = {r["scene_id"] for r in rows}
    return {k: v for k, v in gt.items() if k[0] in scenes}
