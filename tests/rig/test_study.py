"""`uw3hil study estimation`: the Table 1 protocol runs and its figures behave."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

from rig.study import AXES, METHODS, OBJECTS, run_study


def args(**overrides) -> argparse.Namespace:
    base = dict(
        noise_px=2.0,
        estimates=15,
        camera_position_error_mm=0.0,
        camera_angle_error_deg=0.0,
        seed=1,
        json=False,
    )
    return argparse.Namespace(**(base | overrides))


def test_noise_free_taps_give_errors_near_zero():
    results = run_study(args(noise_px=0.0, estimates=2))
    for method in METHODS:
        for point in OBJECTS:
            row = results[method][point]
            assert row["refused"] == 0
            assert all(row["max_abs"][a] < 0.01 for a in AXES), (method, point, row)


def test_more_tap_noise_gives_larger_errors():
    small = run_study(args(noise_px=1.0))
    large = run_study(args(noise_px=6.0))
    method = "two-camera vote"
    worse = sum(
        large[method][p]["avg_abs"]["x_mm"] > small[method][p]["avg_abs"]["x_mm"] for p in OBJECTS
    )
    assert worse == len(OBJECTS)


def test_cli_prints_the_table_beside_the_papers_figures():
    out = subprocess.run(
        [sys.executable, "-m", "rig", "study", "estimation"],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout
    assert "Paper, Table 1" in out and "two-camera vote" in out and "paper (eq. 2)" in out
    data = json.loads(
        subprocess.run(
            [sys.executable, "-m", "rig", "study", "estimation", "--json"],
            capture_output=True,
            text=True,
            check=True,
            timeout=60,
        ).stdout
    )
    assert set(data) == set(METHODS) and set(data["paper (eq. 2)"]) == set(OBJECTS)
