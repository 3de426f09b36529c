"""The one-page summary PNG: the numbers it draws are the recording's, and the tools write it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.test_replay import N_CONTROL, recording  # noqa: F401  (the synthetic recording fixture)
from tools import mcapinfo
from tools.lib import rerun_log, summary


def test_tracking_errors_are_the_controllers_in_mrad_arm_joints_only(recording: Path) -> None:  # noqa: F811
    rec = rerun_log.read_recording(recording)
    errors = summary.tracking_errors(rec, summary._angular_joints(rec))
    assert "gripper" not in errors and "shoulder_yaw" in errors   # the prismatic gripper is not in mrad
    t, v = errors["shoulder_yaw"]
    assert len(t) == N_CONTROL and np.allclose(v, 10.0)   # the fixture's 0.01 rad error


def test_a_wall_page_has_six_panels_with_data(recording: Path, tmp_path: Path) -> None:  # noqa: F811
    bricks = [{"index": i, "error_mm": 0.3 + 0.1 * i, "yaw_error_deg": -0.2, "cycle_s": 5.5 + i, "energy_j": 0.2}
              for i in range(4)]
    out = summary.write_summary(recording, tmp_path / "run.png", {"bricks": bricks})
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    h, w, _ = img.shape
    assert (w, h) == (2 * 520, 3 * 330 + 34)
    coloured = (img.max(axis=2) - img.min(axis=2)) > 60
    for row in range(3):   # every panel holds coloured lines or markers
        for col in range(2):
            y0, x0 = 34 + row * 330 + 30, col * 520 + 70
            assert coloured[y0:y0 + 250, x0:x0 + 430].mean() > 0.001, (row, col)


def test_info_writes_the_summary_next_to_the_recording(recording: Path, tmp_path: Path,  # noqa: F811
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    copy = tmp_path / "run.mcap"
    copy.write_bytes(recording.read_bytes())
    assert mcapinfo.main([str(copy)]) == 0
    assert (tmp_path / "run.png").is_file() and "summary" in capsys.readouterr().out
    assert mcapinfo.main([str(copy), "--no-png"]) == 0


def test_a_montage_tiles_the_3d_views_with_their_captions(tmp_path: Path) -> None:
    from tools import shots
    taken = []
    for k, rgb in enumerate(((200, 30, 30), (30, 200, 30), (30, 30, 200))):
        path = tmp_path / f"s{k}.png"
        Image.new("RGB", (shots.WIDTH, shots.HEIGHT), rgb).save(path)
        taken.append(shots.Shot(path, float(k), {}, {}))
    out = shots.montage(taken, tmp_path / "m.png", ["grasp", "carry", "place"])
    img = np.asarray(Image.open(out).convert("RGB")).astype(int)
    w, h = shots.crop(shots.pixels(taken[0].path.read_bytes()), shots.REGIONS["3-D view"]).shape[1::-1]
    assert img.shape[:2] == (2 * (h + 28), 2 * w)
    for k, rgb in enumerate(((200, 30, 30), (30, 200, 30), (30, 30, 200))):   # each view in its tile
        x, y = (k % 2) * w + w // 2, (k // 2) * (h + 28) + 28 + h // 2
        assert tuple(img[y, x]) == rgb
    assert shots.main([str(tmp_path / "none.mcap"), "--at", "1", "2", "--labels", "one"]) == 2   # before any work
