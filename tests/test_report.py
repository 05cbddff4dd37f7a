"""report.html: one self-contained page with the legend, the per-cut table, the telemetry plots and the
video; rendered in headless Chromium where it is installed."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import cv2
import imageio.v2 as imageio
import numpy as np
import pytest

from vinebench.report import METRIC_NAMES, metric_name, render_report
from vinebench.telemetry import Telemetry

CHROMIUM = Path("/usr/bin/chromium")
WINDOW = (1200, 2000)  # [px] width, height of the screenshot


def _results() -> dict:
    attempt = {"index": 0, "target": {"id": "cut0", "organ": 2, "point": [0, 0, 1], "diameter": 0.006},
               "status": "executed", "reason": None, "cuts": [{"organ": 2, "s": 0.05, "blade_angle_deg": 4.0, "point": [0, 0, 1]}],
               "contacts": [{"with": "vine", "organ": 2, "peak_force_n": 1.5}], "sim_time_s": 3.0,
               "peak_torque_ratio": [0.3, 1.2], "min_joint_margin_rad": 0.2, "self_collisions": 0}
    refused = {"index": 1, "target": {"id": "cut1", "organ": 3, "point": [0.2, 0, 1], "diameter": 0.006},
               "status": "refused", "reason": "unreachable", "detail": "no IK", "cuts": [], "contacts": [], "sim_time_s": 0.0}
    return {"format": "vinebench.trial/1", "seed": 7, "robot": "panda", "source": {"name": "hand-made", "perception": "oracle"},
            "execution": [attempt, refused],
            "scoring": {"gt": [{"organ": 2, "success": False, "reason": "torque_limit", "attempt": 0,
                                "detail": "joint 2 asked for 1.20 x its torque limit"},
                               {"organ": 3, "success": False, "reason": "unreachable", "attempt": 1, "detail": "no IK"}],
                        "damaging": []},
            "metrics": {"gt_cuts": 2, "cut_success_rate": 0.0, "cuts_succeeded": 0, "damaging_cuts": 0,
                        "limit_violations": 1, "failures": {"torque_limit": 1, "unreachable": 1}, "sim_time_s": 3.0,
                        "pruning": {"pp_recall": 1.0}}}


def _folder(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    for name in ("before.png", "overlay.png", "after.png", "robot.png"):
        img = np.zeros((240, 320, 3), np.uint8)
        img[:] = rng.integers(0, 255, 3)
        cv2.circle(img, (160, 120), 60, tuple(int(v) for v in rng.integers(0, 255, 3)), -1)
        cv2.imwrite(str(tmp_path / name), img)
    tel = Telemetry(("j1", "j2"), 0.002)
    for k in range(2000):
        phase = "to_pre" if k < 700 else "approach" if k < 1200 else "close" if k < 1400 else "retreat"
        tel.step(k * 0.002, phase, lambda: 0.001 * abs(np.sin(k / 50)), 2.0 if 1200 <= k < 1300 else 0.0,
                 np.array([0.3, 1.2 if k == 1250 else 0.5]))
    (tmp_path / "telemetry.json").write_text(json.dumps(tel.to_json()))
    return tmp_path


def test_report_shows_the_legend_cut_table_plots_and_readable_metric_names(tmp_path):
    page = render_report(_results(), _folder(tmp_path))
    assert page.count("data:image/png;base64,") == 5 and 'src="http' not in page  # 4 images + the plots
    for text in ("class='legend'", "ground-truth cut (white ring)", "target refused",
                 "<th>side</th><th>tool</th><th>outcome</th><th>failure reason</th>",
                 "bypass shear (default)", "torque_limit", "Cuts over a limit", "limit_violations"):
        assert text in page, text
    assert "<video" not in page
    (tmp_path / "video.mp4").write_bytes(b"")
    assert "<video controls" in render_report(_results(), tmp_path)


def test_every_metric_key_has_a_readable_name():
    assert all(metric_name(k) == v for k, v in METRIC_NAMES.items())
    assert metric_name("some_new_time_s") == "Some new time [s]"


def test_report_renders_in_headless_chromium(tmp_path):
    if not CHROMIUM.is_file():
        pytest.skip("/usr/bin/chromium is not installed (apt-get install chromium)")
    (tmp_path / "trial").mkdir()
    folder = _folder(tmp_path / "trial")
    page = folder / "report.html"
    page.write_text(render_report(_results(), folder))
    shot = tmp_path / "shot.png"
    cmd = [str(CHROMIUM), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", f"--window-size={WINDOW[0]},{WINDOW[1]}",
           page.as_uri()]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    img = imageio.imread(shot)[..., :3]
    assert img.shape == (WINDOW[1], WINDOW[0], 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 500  # images and plots, not a blank page
    # the first table (the cuts) by its header cells' grey; below its header, text, and the red of "failed"
    header = np.flatnonzero((img == 243).all(axis=2).sum(axis=1) > 200)
    assert header.size, "no table header in the screenshot"
    top = int(header[0])
    table = img[top: top + 80]
    assert ((table < 100).all(axis=2)).sum() > 300  # dark text in the rows
    red = (np.abs(table.astype(int) - (165, 29, 29)) < 40).all(axis=2)
    assert red.sum() > 20  # "failed" in the outcome column
