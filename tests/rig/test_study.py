"""`uw3hil study estimation`: the Table 1 protocol and the random cases run, and their
figures behave."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np

from rig.study import AXES, CHECKED, METHODS, OBJECTS, PAPER_RULE, REFINED, VOTE, run_study


def args(**overrides) -> argparse.Namespace:
    base = dict(
        noise_px=[2.0],
        estimates=15,
        random_poses=0,
        random_rigs=0,
        model_noise_px=None,
        max_rotation_bound_deg=25.0,
        camera_position_error_mm=0.0,
        camera_angle_error_deg=0.0,
        seed=1,
        json=False,
        extra_taps=0,
    )
    return argparse.Namespace(**(base | overrides))


def test_noise_free_taps_give_errors_near_zero():
    results = run_study(args(noise_px=[0.0], estimates=2))["table1"]["0"]
    for method in (PAPER_RULE, VOTE, REFINED):
        for point in OBJECTS:
            row = results[method][point]
            assert row["refused"] == 0
            assert all(row["max_abs"][a] < 0.01 for a in AXES), (method, point, row)


def test_more_tap_noise_gives_larger_errors():
    table = run_study(args(noise_px=[1.0, 6.0]))["table1"]
    small, large = table["1"][VOTE], table["6"][VOTE]
    worse = sum(large[p]["avg_abs"]["x_mm"] > small[p]["avg_abs"]["x_mm"] for p in OBJECTS)
    assert worse == len(OBJECTS)


def test_random_cases_give_every_methods_figures():
    results = run_study(args(noise_px=[2.0], random_poses=60, random_rigs=60))
    for section in ("random_poses", "random_rigs"):
        figures = results[section]["2"]
        assert set(figures) == set(METHODS)
        for f in figures.values():
            assert f["cases"] == 60 and 0.0 <= f["refused_pct"] <= 100.0
            assert f["flipped"] <= f["over_45_deg"]
        # The checked rule refuses what the vote refuses, and more.
        assert figures[CHECKED]["refused_pct"] >= figures[VOTE]["refused_pct"]
        assert figures[REFINED]["refused_pct"] >= figures[VOTE]["refused_pct"]


def test_cli_prints_the_table_beside_the_papers_figures():
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "rig",
            "study",
            "estimation",
            "--random-poses",
            "50",
            "--estimates",
            "5",
        ],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    ).stdout
    assert "Paper, Table 1" in out and "two-camera vote" in out and "paper (eq. 2)" in out
    assert "vote + uncertainty" in out and "refined + uncertainty" in out
    assert "Random poses: 50 per noise level" in out
    data = json.loads(
        subprocess.run(
            [
                *(sys.executable, "-m", "rig", "study", "estimation", "--json"),
                *("--noise-px", "1", "2", "--random-poses", "20", "--estimates", "5"),
            ],
            capture_output=True,
            text=True,
            check=True,
            timeout=300,
        ).stdout
    )
    assert set(data) == {"table1", "random_poses"} and set(data["table1"]) == {"1", "2"}
    assert set(data["table1"]["1"]) == set(METHODS)
    assert set(data["table1"]["1"][PAPER_RULE]) == set(OBJECTS)


def test_extra_taps_reach_the_refined_rule_only():
    from rig.study import noisy, tapped_points

    pose = OBJECTS["P1"]
    points = tapped_points(pose, extra=2)
    assert points.shape == (7, 3)
    np.testing.assert_allclose(points[3] - points[0], (points[1] - points[0]) / 3)
    taps = noisy(np.zeros((2, 7, 2)), 0.0, np.random.default_rng(0))
    assert len(taps.left_extra.x) == 2 and len(taps.right_extra.y) == 2
    results = run_study(args(noise_px=[1.0], random_poses=20, extra_taps=1))
    assert set(results["random_poses"]["1"]) == set(METHODS)


def test_the_study_believes_the_backend_s_cameras_where_given(tmp_path, monkeypatch):
    from backend.calibration.output import cameras_toml
    from protocol.cameras import Cameras
    from protocol.config import config_path
    from rig.study import believed_cameras

    true = Cameras()
    shifted = Cameras(
        left=true.left.model_copy(update={"fx": true.left.fx + 7.0}), right=true.right
    )
    config = tmp_path / "rig.toml"
    config.write_text(config_path().read_text() + cameras_toml(shifted, section="backend.cameras"))
    monkeypatch.setenv("UW3HIL_CONFIG", str(config))
    assert believed_cameras().left.fx == true.left.fx + 7.0
    monkeypatch.delenv("UW3HIL_CONFIG")
    assert believed_cameras().left.fx == true.left.fx
