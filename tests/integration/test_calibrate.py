"""`uw3hil calibrate` as its own process against `uw3hil emulator` (another process) over
the remote CAN bus and the emulator's camera streams: the board placed by the harness,
then held in the jaw while the arm moves it over CAN; the result against the configured
cameras. The quick case takes few views (its tolerances are the few views', wider than
the acceptance's); the full one takes them all and holds the acceptance figures. It meets
them in some runs, not all (docs/calibration.md), so it is run on demand, not by CI:
./uw3hil test -m full_calibration"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from protocol.cameras import Cameras
from rig.processes import RigOptions, running_rig

pytestmark = pytest.mark.processes

# The underwater look as the rig renders it, but for the marine snow: flakes drifting
# over the corners would bias them (docs/calibration.md).
SETTINGS = {"UW3HIL_EMULATOR__LOOK__MARINE_SNOW": "0"}
HAND_EYE_RMS_PX = 0.7


def calibrate(rig, out, *extra: str) -> subprocess.CompletedProcess:
    command = [
        sys.executable,
        "-m",
        "rig",
        "calibrate",
        "run",
        "-i",
        rig.interface,
        "-c",
        rig.channel,
        "--left",
        f"{rig.video_url}/cameras/left.mjpg",
        "--right",
        f"{rig.video_url}/cameras/right.mjpg",
        "--emulator-harness",
        rig.harness_url,
        "--hand-eye",
        "--out",
        str(out),
        *extra,
    ]
    env = {**os.environ, **SETTINGS}
    return subprocess.run(command, env=env, capture_output=True, text=True, timeout=1500)


def check(out, tolerances: dict) -> dict:
    configured = Cameras()
    calibrated = Cameras.model_validate(
        tomllib.loads((out / "cameras.toml").read_text())["cameras"]
    )
    report = json.loads((out / "report.json").read_text())
    assert (out / "coverage.png").stat().st_size > 1000
    assert (out / "left.yaml").exists() and (out / "right.yaml").exists()
    difference = report["difference_from_configured"]
    for name in ("left", "right"):
        d = difference[name]
        assert abs(d["fx_pct"]) < tolerances["focal_pct"], d
        assert abs(d["fy_pct"]) < tolerances["focal_pct"], d
        assert abs(d["cx_px"]) < tolerances["principal_px"], d
        assert abs(d["cy_px"]) < tolerances["principal_px"], d
        assert abs(d["distortion"][0]) < tolerances["k1"], d
        assert d["position_mm"] < tolerances["position_mm"], d
        assert d["rotation_deg"] < tolerances["rotation_deg"], d
        assert report["intrinsics"][name]["rms_px"] < tolerances["rms_px"]
    assert difference["stereo"]["translation_mm"] < tolerances["stereo_mm"]
    assert difference["stereo"]["rotation_deg"] < tolerances["stereo_deg"]
    assert report["stereo"]["rms_px"] < tolerances["rms_px"]
    # The board in the jaw is 1.9 m away, its corners found less sharply (about 0.4 px
    # RMS from their true projections, measured): the hand-eye's own RMS is that.
    assert report["hand_eye"]["rms_px"] < HAND_EYE_RMS_PX
    # The section is the configured one's kind: loaded as the hand-typed one.
    np.testing.assert_allclose(calibrated.left.K(), configured.left.K(), rtol=0.05)
    return report


def test_a_quick_calibration_on_the_emulator(tmp_path):
    with running_rig(RigOptions(video=True, settings=SETTINGS)) as rig:
        done = calibrate(rig, tmp_path, "--per-camera", "10", "--postures", "6")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "hand-eye: 6 arm postures about 3 centre(s)" in done.stderr
    check(
        tmp_path,
        {
            # Ten views a camera and six postures: a few pixels of principal point, a
            # fraction of a degree (a wrong frame or sign is metres and tens of degrees off).
            "focal_pct": 1.5,
            "principal_px": 6.0,
            "k1": 0.03,
            "position_mm": 25.0,
            "rotation_deg": 1.2,
            "stereo_mm": 10.0,
            "stereo_deg": 0.8,
            "rms_px": 0.6,
        },
    )


@pytest.mark.full_calibration
def test_the_full_calibration_meets_the_acceptance_figures(tmp_path):
    with running_rig(RigOptions(video=True, settings=SETTINGS)) as rig:
        done = calibrate(rig, tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    check(
        tmp_path,
        {
            "focal_pct": 0.3,
            "principal_px": 1.0,
            "k1": 0.01,
            "position_mm": 3.0,
            "rotation_deg": 0.2,
            "stereo_mm": 2.0,
            "stereo_deg": 0.1,
            "rms_px": 0.3,
        },
    )
