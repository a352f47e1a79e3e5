"""The cable gripping task's times for `uw3hil bench --json`: the scripted operator does the
task once in each mode (scenarios/default-*.toml, each on a fresh rig of separate
processes, as `uw3hil run` does) and the total of the three steps is reported.

- ``task_assisted_s``: approaching + seizing + displacing with the assistance for the
  gross motions (paper Sec. 5: 101.59 s on average for its expert operators);
- ``task_conventional_s``: the same by joint-by-joint tele-operation (paper: 130.33 s);
- ``task_simulated``: always true: a scripted operator on the emulated arm, not people on
  the real one; the figures show what the rig and the API allow, not the paper's study.

A run that does not succeed gives None for its figure and says why on stderr.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..scenario import load_scenario

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
MODES = ("assisted", "conventional")


def _progress(text: str) -> None:
    print(f"bench: task: {text}", file=sys.stderr, flush=True)


def task_figures(config: str | None = None) -> dict:
    """``{"task_assisted_s", "task_conventional_s", "task_simulated": True}``, s."""
    from ..scenario.run import run_scenario  # the backend's imports, only when measured

    figures: dict = {}
    for mode in MODES:
        scenario = load_scenario(SCENARIOS / f"default-{mode}.toml", config)
        report = run_scenario(scenario, _progress, config=config)
        if report["passed"]:
            figures[f"task_{mode}_s"] = report["total_s"]
            _progress(f"{mode}: {report['total_s']:.1f} s ({report['steps_s']})")
        else:
            figures[f"task_{mode}_s"] = None
            _progress(f"{mode}: no figure, the run ended in {report['result']}: {report['reason']}")
    figures["task_simulated"] = True
    return figures
