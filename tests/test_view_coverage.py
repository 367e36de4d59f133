"""benchmarks/view_coverage.py: how far the poses of a scene are from a view plan's views."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks import view_coverage as vc  # noqa: E402
from detect.voting import ray_rotations  # noqa: E402
from gen.conventions import rot_z  # noqa: E402
from gen.viewsampling import sample_views  # noqa: E402


def _scene(tmp_path, poses) -> Path:
    """A BOP scene folder holding only scene_gt.json: image i shows object 1 at poses[i] = (R, t mm)."""
    s = tmp_path / "test" / "000001"
    s.mkdir(parents=True)
    gt = {str(i): [{"obj_id": 1, "cam_R_m2c": np.asarray(R).ravel().tolist(), "cam_t_m2c": list(map(float, t))}]
          for i, (R, t) in enumerate(poses)}
    (s / "scene_gt.json").write_text(json.dumps(gt))
    (s / "scene_camera.json").write_text(json.dumps({k: {"cam_K": [600, 0, 320, 0, 600, 240, 0, 0, 1]} for k in gt}))
    return s


def test_a_view_seen_off_axis_is_at_zero_and_a_roll_at_its_angle(tmp_path):
    views = sample_views(2)
    Rv = views["R"][17]
    t_off = np.array([250.0, -180.0, 900.0])                      # off the optical axis
    # the same appearance off-axis: the view's rotation turned by the ray from the axis to t
    R_off = ray_rotations(np.array([[0.0, 0.0, 1.0]]), t_off[None])[0] @ Rv
    rolled = rot_z(np.radians(30.0)) @ Rv                          # turned 30 degrees about the optical axis
    s = _scene(tmp_path, [(R_off, t_off), (rolled, [0.0, 0.0, 800.0])])
    Rs = vc.axis_poses([s], None)[1]
    np.testing.assert_allclose(Rs[0], Rv, atol=1e-9)              # the ray correction undone exactly
    ang, j = vc.nearest_view(Rs, views["R"])
    assert ang[0] == pytest.approx(0.0, abs=1e-4) and j[0] == 17
    assert ang[1] > 10.0                                           # no view of the plain plan is rolled
    plan = sample_views(2, inplane_deg=(0.0, 30.0))
    ang2, j2 = vc.nearest_view(Rs, plan["R"])
    assert ang2[1] == pytest.approx(0.0, abs=1e-4) and plan["inplane"][j2[1]] == 30.0


def test_the_command_prints_per_object_rows_and_the_median(tmp_path):
    views = sample_views(2)
    s = _scene(tmp_path, [(rot_z(np.radians(a)) @ views["R"][3], [0.0, 0.0, 700.0]) for a in (0.0, 20.0, 40.0)])
    out = subprocess.run([sys.executable, str(REPO / "benchmarks" / "view_coverage.py"), "--scenes", str(tmp_path),
                          "--inplane", "0", "20", "40"], capture_output=True, text=True, check=True).stdout
    row = next(line.split() for line in out.splitlines() if line.split()[:1] == ["1"])
    assert row[1] == "3" and float(row[2]) == pytest.approx(0.0, abs=0.05)
    assert json.loads(out.strip().splitlines()[-1])["median_deg"] == pytest.approx(0.0, abs=0.05)
