"""`uw3hil bench`: the rig's timing figures, measured on real processes, by section.

- emulator: the controller over the wire (`wire`); cost: the emulator's own CPU
  (`emulator`); render: the camera renderer (`render`);
- replay: a log recorded off the rig played back (`replay`); backend: the control loop
  and the assisted motion (`backend`); collision: the collision model's distance query
  and path check (`collision`); video: the cameras (`video`); sources: the backend's
  reader per kind of camera source, from ffmpeg (`sources`);
- operator: the whole rig with viewers and the page in Chromium, the rig's CPU, then under
  load (`operator`, `load`, `station`); task: the scripted task (`task`); security: the
  API under hostile input (`security`); soak, on request: 10 minutes of use (`soak`).

`--only SECTION` picks sections; the figures print as one JSON object with ``--json``.
"""

from __future__ import annotations

import argparse
import importlib
import json

from .wire import run_bench

# Section -> (its module in this package, its figures function). Imported only when the
# section runs: the backend's pulls in OpenCV and SciPy, the operator's Playwright.
MEASURED_BY = {
    "cost": ("emulator", "emulator_figures"),
    "render": ("render", "render_figures"),
    "replay": ("replay", "replay_figures"),
    "backend": ("backend", "backend_figures"),
    "collision": ("collision", "collision_figures"),
    "video": ("video", "video_figures"),
    "sources": ("sources", "source_figures"),
    "operator": ("operator", "operator_figures"),
    "task": ("task", "task_figures"),
    "security": ("security", "security_figures"),
    "soak": ("soak", "soak_figures"),
}
SECTIONS = ("emulator", *MEASURED_BY)  # "emulator": the controller over the wire
DEFAULT_SECTIONS = tuple(s for s in SECTIONS if s != "soak")  # the soak takes 10 minutes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object only")
    parser.add_argument("--duration", type=float, default=10.0, help="round-trip run, s")
    parser.add_argument("--corrupt", type=int, default=3000, help="corrupted frames to inject")
    parser.add_argument(
        "--emulator-only", action="store_true", help="only the emulator's and the bus's figures"
    )
    parser.add_argument(
        "--only",
        action="append",
        choices=SECTIONS,
        metavar="SECTION",
        help=f"only these sections (repeatable): {', '.join(SECTIONS)}; default: all but soak",
    )
    parser.add_argument(
        "--soak-minutes", type=float, default=10.0, help="how long the soak runs, min"
    )


def run(args: argparse.Namespace) -> int:
    sections = args.only or (["emulator"] if args.emulator_only else DEFAULT_SECTIONS)
    figures = run_bench(args.duration, args.corrupt) if "emulator" in sections else {}
    for section, (module, function) in MEASURED_BY.items():
        if section in sections:
            measure = getattr(importlib.import_module(f".{module}", __package__), function)
            figures |= measure(args.soak_minutes) if section == "soak" else measure()
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key:45s} {value}")
    return 0
