"""`uw3hil faults --quick` as CI runs it: every case of the subset ran and passed, and
the JSON report, read on its own, shows the safety properties.

The suite judges itself; these checks re-read its figures against tolerances of their
own, so a suite that reported "passed" over figures that say otherwise is caught too.
Times are only required to exist (finite): on a shared machine they are reported, not
asserted.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from rig.faults import select

pytestmark = [
    pytest.mark.processes,
    pytest.mark.hil,
]

STILL_RAD = 1e-3  # 0.06 deg: a stopped arm's truth moves by exactly zero; this is slack
SUITE_TIMEOUT_S = 1200  # the quick subset takes ~1 min on two idle cores; CI may be busy
NO_ARM_AFTER = {"emulator-crash"}  # the arm went with the killed emulator process


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> tuple[subprocess.CompletedProcess, dict]:
    report = tmp_path_factory.mktemp("faults") / "faults.json"
    run = subprocess.run(
        [sys.executable, "-m", "rig", "faults", "--quick", "--json", str(report)],
        capture_output=True,
        text=True,
        timeout=SUITE_TIMEOUT_S,
    )
    assert report.exists(), run.stderr[-2000:]
    return run, json.loads(report.read_text(encoding="utf-8"))


def test_every_quick_case_ran_and_passed(quick_run):
    run, report = quick_run
    expected = [case.name for case in select(quick=True)]
    assert [case["name"] for case in report["cases"]] == expected
    failed = {c["name"]: c["detail"] for c in report["cases"] if not c["passed"]}
    assert not failed, f"{failed}\n{run.stdout}"
    assert run.returncode == 0, run.stderr[-2000:]


def test_the_table_names_every_case_and_its_safe_reaction(quick_run):
    run, report = quick_run
    for case in report["cases"]:
        assert case["name"] in run.stdout
        assert case["expected"] in run.stdout
    assert "time ms" in run.stdout and "motion rad" in run.stdout


def test_the_figures_show_the_safety_properties(quick_run):
    _, report = quick_run
    for case in report["cases"]:
        name = case["name"]
        time_ms = case["time_to_safe_ms"]
        assert time_ms is not None and math.isfinite(time_ms) and time_ms >= 0, name
        assert case["wrong_frames_accepted"] in (None, 0), name
        motion = case["motion_after_stop_rad"]
        if name in NO_ARM_AFTER:
            assert motion is None, name
        else:
            assert motion is not None and motion < STILL_RAD, name


def test_progress_goes_to_stderr_per_case(quick_run):
    run, report = quick_run
    for case in report["cases"]:
        assert f"{case['name']}:" in run.stderr
