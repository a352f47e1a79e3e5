"""Collecting the views: scripted by the emulator's harness, or as an operator moves the
board in front of real cameras; and the hand-eye views, the arm moving the board.

A view is the pair (left detection, right detection), either None where that camera did
not see the board.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from backend.calibration.detect import BoardDetector, Detection
from backend.kinematics import ArmKinematics

from .arm import ArmDriver, PostureCheck
from .capture import BoardHarness, StereoGrabber

Pair = tuple[Detection | None, Detection | None]
Progress = Callable[[str], None]
STILL_PX = 0.7  # the board moved less than this between two frames: held still
LIVE_POLL_S = 0.15


@dataclass
class Views:
    """The views collected, and the image size (width, height) px."""

    pairs: list[Pair] = field(default_factory=list)
    size: tuple[int, int] | None = None


def _detect(detector: BoardDetector, images: Sequence[np.ndarray], views: Views) -> Pair:
    h, w = images[0].shape[:2]
    views.size = views.size or (w, h)
    if images[1].shape[:2] != (h, w):
        raise ValueError(
            f"the cameras' images differ in size: {w}x{h} and "
            f"{images[1].shape[1]}x{images[1].shape[0]}"
        )
    return detector.detect(images[0]), detector.detect(images[1])


def _seen(pair: Pair) -> str:
    return " / ".join("-" if d is None else f"{d.count}{' (all)' if d.full else ''}" for d in pair)


def scripted_views(
    grabber: StereoGrabber,
    harness: BoardHarness,
    detector: BoardDetector,
    placements: Sequence[np.ndarray],
    progress: Progress,
) -> Views:
    """The board put at each of ``placements`` (base frame) by the harness, seen by both."""
    views = Views()
    try:
        for k, pose in enumerate(placements, 1):
            after = harness.place(pose)
            pair = _detect(detector, grabber.grab(after), views)
            views.pairs.append(pair)
            progress(f"view {k}/{len(placements)}: corners seen left / right {_seen(pair)}")
    finally:
        harness.place(None)
    return views


def _moved_px(a: Detection, b: Detection) -> float:
    """Mean displacement of the corners two detections share, px (inf: none shared)."""
    _, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
    if len(ia) == 0:
        return float("inf")
    return float(np.linalg.norm(a.pixels[ia] - b.pixels[ib], axis=1).mean())


def live_views(
    grabber: StereoGrabber,
    detector: BoardDetector,
    count: int,
    min_move_px: float,
    timeout_s: float,
    progress: Progress,
) -> Views:
    """Views taken as an operator moves the board: a view is taken whenever the board is
    fully seen by at least one camera, held still (two frames within `STILL_PX`) and
    ``min_move_px`` away from every view taken before (in a camera that sees it)."""
    views, last = Views(), (None, None)
    deadline = time.monotonic() + timeout_s
    while len(views.pairs) < count and time.monotonic() < deadline:
        pair = _detect(detector, grabber.grab(time.time()), views)
        still = all(
            d is None or (p is not None and _moved_px(d, p) < STILL_PX)
            for d, p in zip(pair, last, strict=True)
        )
        last = pair
        if not still or not any(d is not None and d.full for d in pair):
            time.sleep(LIVE_POLL_S)
            continue
        new = all(
            any(
                d is not None and p is not None and _moved_px(d, p) >= min_move_px
                for d, p in zip(pair, taken, strict=True)
            )
            for taken in views.pairs
        )
        if new:
            views.pairs.append(pair)
            progress(f"view {len(views.pairs)}/{count}: corners seen left / right {_seen(pair)}")
    return views


@dataclass
class HandEyeViews:
    """The TCP poses (4x4, base; FK of the joint feedback at each stop), the joint angles
    read (rad) and the views there."""

    tcp_poses: list[np.ndarray] = field(default_factory=list)
    joints: list[np.ndarray] = field(default_factory=list)
    views: Views = field(default_factory=Views)
    watchdog_recoveries: int = 0
    """Watchdog stops (late commands) the arm's driver re-enabled from."""


def hand_eye_views(
    driver: ArmDriver,
    check: PostureCheck,
    grabber: StereoGrabber,
    detector: BoardDetector,
    groups: Sequence[Sequence[np.ndarray]],
    progress: Progress,
    on_centre: Callable[[], None] | None = None,
) -> HandEyeViews:
    """Per group (a centre first, then the motions about it), the arm to each posture in
    turn (straight from the last where that path is clear, else by the centre); at rest,
    the joint feedback and the views. A group whose centre cannot be reached on a clear
    straight path is left out (the first must be reachable). ``on_centre``: called once
    the arm first stands at a centre (the harness puts the board in the jaw there)."""
    out = HandEyeViews()
    here = driver.positions()
    if here is None:
        raise RuntimeError("no joint feedback from the controller")
    total, k = sum(len(g) for g in groups), 0
    for n, postures in enumerate(groups):
        centre = postures[0]
        why = check.path_clear(here, centre)
        if why is not None and n == 0:
            raise RuntimeError(
                f"the straight way to the calibration posture "
                f"{np.degrees(centre).round(1).tolist()} deg is not clear: {why}; bring the "
                "arm nearer it first"
            )
        if why is not None:
            progress(
                f"left out the postures about centre {n + 1}: the way there is not clear: {why}"
            )
            k += len(postures)
            continue
        driver.move_to(centre)
        here = centre
        if on_centre is not None and n == 0:
            on_centre()
        here = _views_about(driver, check, grabber, detector, postures, progress, out, k, total)
        k += len(postures)
    out.watchdog_recoveries = driver.recoveries
    return out


def _views_about(
    driver: ArmDriver,
    check: PostureCheck,
    grabber: StereoGrabber,
    detector: BoardDetector,
    postures: Sequence[np.ndarray],
    progress: Progress,
    out: HandEyeViews,
    k0: int,
    total: int,
) -> np.ndarray:
    """The views at each posture of one group; where the arm ends, rad."""
    kinematics: ArmKinematics = driver.kinematics
    centre, here = postures[0], postures[0]
    for k, goal in enumerate(postures, 1):
        if k > 1 and check.path_clear(here, goal) is not None:
            driver.move_to(centre)
        q = driver.move_to(goal)
        here = goal
        after = time.time()
        pair = _detect(detector, grabber.grab(after), out.views)
        out.joints.append(q)
        out.tcp_poses.append(kinematics.fk(q))
        out.views.pairs.append(pair)
        progress(f"arm pose {k0 + k}/{total}: corners seen left / right {_seen(pair)}")
    return here
