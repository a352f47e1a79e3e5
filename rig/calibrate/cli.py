"""`uw3hil calibrate`: the cameras' calibration from a ChArUco board (docs/calibration.md).

    uw3hil calibrate run [--emulator-harness URL] [--hand-eye] [--out DIR]
    uw3hil calibrate import LEFT.yaml RIGHT.yaml

``run`` reads both cameras as the backend does (their ``source``) and takes
views of the board: placed by the emulator's harness through a scripted list, or, on a
real rig, whenever the board an operator holds up is fully seen, still, and has moved
enough since the last view. With ``--hand-eye`` the arm then moves the board held in its
jaw through checked postures over CAN, and the cameras' poses in the base frame come from
the joint feedback and forward kinematics. It writes the ``[cameras]`` section, the same
as ``[backend.cameras]``, ROS camera_info files, a report and a coverage picture.
``import`` turns camera_info files into a ``[cameras]`` section, the poses taken from the
rig's configuration.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from backend.calibration import CalibrationError
from backend.calibration.detect import BoardDetector
from backend.calibration.output import cameras_from_camera_info, cameras_toml
from backend.config import BackendConfig
from protocol.board import DEFAULT_BOARD, BoardSpec
from protocol.cameras import Cameras
from protocol.cli_args import add_bus_arguments, add_config_argument, bus_from_args
from protocol.client import UW3Client
from protocol.config import load_section
from protocol.site import SiteConfig

from . import poses
from .arm import ArmDriver, PostureCheck, board_in_tcp, posture_groups
from .capture import BoardHarness, CaptureError, StereoGrabber
from .result import report, solve, summary_lines, write
from .session import hand_eye_views, live_views, scripted_views


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    run = sub.add_parser("run", help="take views of the board and calibrate both cameras")
    add_config_argument(run)
    add_bus_arguments(run)
    run.add_argument(
        "--left", help="camera 1's source (default: the backend's, [cameras.left] source)"
    )
    run.add_argument(
        "--right", help="camera 2's source (default: the backend's, [cameras.right] source)"
    )
    run.add_argument(
        "--emulator-harness",
        metavar="URL",
        help="the emulator's test harness: it places the board through a scripted list "
        "(never on a real rig: there an operator holds the board up)",
    )
    run.add_argument(
        "--hand-eye",
        action="store_true",
        help="then move the arm over CAN with the board in its jaw, for the cameras' poses "
        "in the base frame (with --emulator-harness the harness puts it in the jaw)",
    )
    run.add_argument("--out", type=Path, default=Path("calibration"), help="output directory")
    run.add_argument(
        "--per-camera",
        type=int,
        default=poses.PER_CAMERA,
        help="scripted views per camera (with --emulator-harness)",
    )
    run.add_argument(
        "--postures", type=int, default=None, help="hand-eye arm postures, at most (default all)"
    )
    run.add_argument("--views", type=int, default=40, help="live views to take (real cameras)")
    run.add_argument(
        "--min-move-px", type=float, default=40.0, help="live: how far the board must move"
    )
    run.add_argument("--timeout-s", type=float, default=600.0, help="live: give up after this")
    run.add_argument("--fix-k3", action="store_true", help="hold the distortion's k3 at zero")
    _board_arguments(run)
    imp = sub.add_parser("import", help="camera_info YAML files -> a [cameras] section")
    add_config_argument(imp)
    imp.add_argument("left", type=Path, help="camera 1's camera_info YAML")
    imp.add_argument("right", type=Path, help="camera 2's camera_info YAML")
    imp.add_argument("--section", default="cameras", help="cameras (default) or backend.cameras")


def _board_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("board", "the ChArUco board (default: the emulator's)")
    group.add_argument("--squares", default=None, metavar="XxY", help="squares, e.g. 7x5")
    group.add_argument("--square-mm", type=float, default=None, help="a square's side, mm")
    group.add_argument("--marker-mm", type=float, default=None, help="a marker's side, mm")
    group.add_argument("--dictionary", default=None, help="e.g. DICT_4X4_50")


def board_from_args(args: argparse.Namespace) -> BoardSpec:
    values = DEFAULT_BOARD.model_dump()
    if args.squares:
        try:
            x, y = (int(n) for n in args.squares.lower().split("x"))
        except ValueError:
            raise CalibrationError(f"--squares {args.squares!r}: expected XxY, e.g. 7x5") from None
        values.update(squares_x=x, squares_y=y)
    if args.square_mm is not None:
        values["square_m"] = args.square_mm / 1000
    if args.marker_mm is not None:
        values["marker_m"] = args.marker_mm / 1000
    if args.dictionary:
        values["dictionary"] = args.dictionary
    return BoardSpec.model_validate(values)


def say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    if args.action == "import":
        return _import(args)
    config = args.config
    board = board_from_args(args)
    reference = load_section("cameras", Cameras, config)
    streams = load_section("backend", BackendConfig, config).streams
    left = args.left or streams.left or reference.left.source
    right = args.right or streams.right or reference.right.source
    if not left or not right:
        print("uw3hil calibrate: no camera source: give --left and --right", file=sys.stderr)
        return 3
    detector = BoardDetector(board)
    harness = BoardHarness(args.emulator_harness) if args.emulator_harness else None
    try:
        with StereoGrabber(left, right) as grabber:
            views = _views(args, grabber, harness, detector, reference, board)
            hand_eye = _hand_eye(args, grabber, harness, detector, board, config)
        calibration = solve(views, hand_eye, reference, fix_k3=args.fix_k3)
    except (CalibrationError, CaptureError, RuntimeError) as exc:
        print(f"uw3hil calibrate: {exc}", file=sys.stderr)
        return 3
    finally:
        if harness is not None:
            harness.close()
    summary = report(calibration, reference, hand_eye)
    paths = write(args.out, calibration, views, summary, hand_eye)
    for line in summary_lines(calibration, summary):
        print(line)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _views(args, grabber, harness, detector, reference, board):
    if harness is not None:
        placements = [p for _, p in poses.intrinsic_poses(reference, board, args.per_camera)]
        placements += poses.stereo_poses(reference, board)
        say(f"{len(placements)} board poses, placed by the emulator's harness")
        return scripted_views(grabber, harness, detector, placements, say)
    say(
        f"hold the board up to the cameras and move it: a view is taken when it is fully seen, "
        f"still, and {args.min_move_px:g} px from the views before ({args.views} views)"
    )
    return live_views(grabber, detector, args.views, args.min_move_px, args.timeout_s, say)


def _hand_eye(args, grabber, harness, detector, board, config):
    if not args.hand_eye:
        return None
    site = load_section("site", SiteConfig, config)
    collision = load_section("backend", BackendConfig, config).collision
    check = PostureCheck(site, board, collision)
    groups = []
    for group in posture_groups():
        checked = check.check(group)
        for why in checked.refused:
            say(f"left out: {why}")
        if checked.postures and np.array_equal(checked.postures[0], group[0]):
            groups.append(checked.postures)
    if args.postures:
        groups = _first(groups, args.postures)
    count = sum(len(g) for g in groups)
    say(f"hand-eye: {count} arm postures about {len(groups)} centre(s), the board in the jaw")
    if harness is None and sys.stdin.isatty():
        input("put the board in the jaw, stand clear of the arm, then press Enter: ")
    on_centre = None if harness is None else lambda: harness.place(board_in_tcp(board), "tcp")
    with UW3Client(bus_from_args(args)) as client:
        driver = ArmDriver(client)
        driver.start()
        try:
            return hand_eye_views(driver, check, grabber, detector, groups, say, on_centre)
        finally:
            driver.stop()
            if harness is not None:
                harness.place(None)


def _first(groups: list[list[np.ndarray]], count: int) -> list[list[np.ndarray]]:
    """The first ``count`` postures, taken from the groups in turn (each its centre first)."""
    out = [[] for _ in groups]
    taken, depth = 0, 0
    while taken < count and any(depth < len(g) for g in groups):
        for i, group in enumerate(groups):
            if depth < len(group) and taken < count:
                out[i].append(group[depth])
                taken += 1
        depth += 1
    return [g for g in out if g]


def _import(args: argparse.Namespace) -> int:
    poses_from = load_section("cameras", Cameras, args.config)
    try:
        cameras = cameras_from_camera_info(args.left, args.right, poses_from)
    except CalibrationError as exc:
        print(f"uw3hil calibrate import: {exc}", file=sys.stderr)
        return 3
    comment = f"intrinsics from {args.left.name} and {args.right.name}; poses as configured"
    print(cameras_toml(cameras, comment, args.section))
    return 0
