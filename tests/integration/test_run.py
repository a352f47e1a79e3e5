"""`uw3hil run` does the whole cable gripping task from a fresh start, in both modes: a
scripted operator on the public API of a rig of separate processes on the `remote` bus.

The runner judges success from the emulator's truth itself; this test checks its report
and, independently, the final truth snapshot in it: the tool's own jaws (where the tool's
pose puts them) lie on the cable's axis, the arm at rest, no contact counted."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from emulator.config import EmulatorConfig
from emulator.world import geometry as geo
from protocol.config import load_section

pytestmark = [
    pytest.mark.processes,
    pytest.mark.hil,  # minutes long: CI's HIL stage runs it (`./uw3hil test -m hil`)
]

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
RUN_TIMEOUT_S = 1800  # generous: a cold start on a busy two-core machine, then the task
STEPS = ("approaching", "seizing", "displacing")
AT_REST_RAD_S = 0.01
WORLD_ORDER = ("jaw_opened", "jaw_closed", "tool_seized", "tool_closed", "cable_gripped")


def run(scenario: Path, tmp_path: Path) -> tuple[subprocess.CompletedProcess, dict]:
    report = tmp_path / "report.json"
    done = subprocess.run(
        [sys.executable, "-m", "rig", "run", str(scenario), "--report", str(report)],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
        cwd=tmp_path,  # nothing lands in the source tree
    )
    assert done.returncode == 0, done.stderr[-4000:]
    return done, json.loads(report.read_text(encoding="utf-8"))


@pytest.mark.parametrize("mode", ["assisted", "conventional"])
def test_the_scripted_operator_grips_the_cable(tmp_path, mode):
    done, report = run(SCENARIOS / f"default-{mode}.toml", tmp_path)
    assert json.loads(done.stdout) == report
    assert (report["mode"], report["result"], report["passed"]) == (mode, "success", True)
    assert report["simulated"] is True and report["reason"] is None

    steps = report["steps_s"]
    assert set(steps) == set(STEPS)
    assert all(steps[name] > 0 for name in STEPS), steps
    assert report["total_s"] == pytest.approx(sum(steps.values()), abs=0.02)
    assert "approaching" in done.stderr and "displacing" in done.stderr  # progress lines

    # The world's own switch events, in the task's order (its steps from them, too).
    kinds = [e["kind"] for e in report["events"]]
    firsts = [kinds.index(kind) for kind in WORLD_ORDER]
    assert firsts == sorted(firsts), kinds
    assert set(report["world_steps_s"]) == set(STEPS)
    assert (len(report["assist"]) == 2) == (mode == "assisted")

    # Independently of the runner's judgement: where the tool is at the end.
    truth = report["final"]["truth"]
    world = truth["world"]
    assert world["seized"] and world["cable_gripped"]
    contacts = [e for e in report["events"] if e["kind"].startswith("contact")]
    assert world["contacts_begun"] == 0, contacts  # touched nothing it was not meant to
    scene = load_section("emulator", EmulatorConfig).scene
    centre, _ = geo.tool_grip(scene.tool, np.array(world["tool"]["pose"]))
    on_cable, _, _ = geo.cable_closest(scene.cable, centre)
    distance_mm = 1000 * float(np.linalg.norm(centre - on_cable))
    assert distance_mm <= scene.grasp.cable_tolerance_mm, distance_mm
    assert max(abs(v) for v in truth["joint_speeds_rad_s"]) < AT_REST_RAD_S
    assert truth["controller_state"] == "ENABLED"
