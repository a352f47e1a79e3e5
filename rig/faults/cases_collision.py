"""The collision cases: the backend keeping the arm off the ROV, the bucket, the seabed
and itself, and the emulator's world stopping a joint driven into a solid when nothing
else does (commands straight over CAN, no backend in the way).

Judged from the emulator's truth: the joint angles and speeds, its count of contacts
(``contacts_begun``) and events, and, where a jog stops short of a solid, how near the
arm stands by the world's own exact distances (`Harness.clearance`). A refused goal's
``time ms`` is how long the refusal took (`POST /plan` asked → answered), its ``motion``
the arm's travel from the request on; a jog's time runs from its first command to the
arm at rest, its motion is the travel while the jog keeps pushing.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from backend.kinematics import ArmKinematics
from protocol.cameras import Cameras
from protocol.config import load_section
from protocol.messages import MotionCommand
from protocol.site import SiteConfig, bucket_solids
from protocol.urdf import load_robot

from .cases import BACKEND, OBSERVE_S, Case, Result, judge, with_detail
from .drive import ZERO, CanDriver, TeleopDriver
from .rig import FaultRig, TruthRecorder

WRIST_PITCH = 3  # joint 4, 0-based
INTO_THE_FRAME = (0.0, 0.0, 0.0, 0.2, 0.0, 0.0)
"""From the near-frame posture (`rig.NEAR_FRAME_DEG`), the wrist pitching up: the lower
finger onto the ROV frame's front face after some 16 deg, in under 1.5 s at this speed."""
OUT_OF_IT = tuple(-v for v in INTO_THE_FRAME)
JOG_S = 10.0
BACK_OUT_S = 2.0
BACKED_OUT_RAD = 0.05
"""Wrist-pitch travel that shows the way out is not held back (it started 0.1-0.3 rad
from its lower limit)."""
CONTACT_WAIT_S = 6.0
CARRIED_MM = 10.0  # the jog must have been let some way toward the frame before it stopped
LAG_MM = 3.0
"""The hydraulics' lag may carry the arm this far past where the guard stopped it."""
JAW_AND_WRIST = ("jaw_left_finger", "jaw_right_finger", "wrist_roll_link")
STOP_MM = BACKEND.collision.stop_clearance_mm
OFFSET_M = BACKEND.assist.approach_offset_mm / 1000
SITE = load_section("site", SiteConfig)

GOAL_PAST_THE_BUCKET_WALL_M = (1.3, -0.75, -1.2)
"""In the bucket's corner, past its -y wall, the default object's orientation."""
GOAL_UNDER_THE_SEABED_M = (1.1, 0.1, SITE.seabed_z_m - 0.01)
DOWNWARD_DEG = (0.0, 40.0, -10.0, 10.0, 0.0, 90.0)
"""A posture whose jaw points 40 deg down: the goal under the seabed takes its orientation
(pointing more steeply, the approach axis runs along the cameras' lines of sight, and
the taps cannot tell its direction)."""
FOLDED_WRIST_DEG = (-8.6, 63.0, -7.8, -48.8, -50.1, 24.1)
"""Stretched out and pitched down, the wrist yawed back within 14 mm of the forearm; its
TCP pose is the goal, which the IK reaches the same way from the boot posture, and the
cameras see the object in front of it."""
FOLDED_TAP_LENGTH_M = 0.4
"""Its object is seen nearly end-on: with X and Y tapped 0.2 m along its axes the estimate
is refused as too uncertain (Z within 43 deg, 95 %); 0.4 m along, it is accepted."""


def jog_into_rov_frame(rig: FaultRig) -> Result:
    api, truth = rig.api(), TruthRecorder(rig.harness)
    with truth:
        api.enable()
        api.ok("PUT", "/mode", {"mode": "teleop"})
        start_mm = _nearest_mm(rig, "rov_frame")
        started = time.monotonic()
        with TeleopDriver(rig.api("op"), INTO_THE_FRAME):
            time.sleep(JOG_S)  # slowed, then stopped short, while it keeps pushing
            stopped_mm = _nearest_mm(rig, "rov_frame")
            seen = api.state()["clearance"] or {}
        t0 = rig.harness.emulator_time(started)
        checks = {
            f"stopped >= {STOP_MM:.0f} mm from the frame": stopped_mm >= STOP_MM - LAG_MM,
            "carried toward the frame first": stopped_mm < start_mm - CARRIED_MM,
            "no contact in the truth": _contacts(rig) == 0,
        }
        result = judge(truth, t0, None, None, checks, moving_at_t0=False)
        stopped = truth.latest().q
        with TeleopDriver(rig.api("op"), OUT_OF_IT):
            time.sleep(BACK_OUT_S)
        backed = stopped[WRIST_PITCH] - truth.latest().q[WRIST_PITCH]
    api.close()
    _check(result, "backing out allowed", backed > BACKED_OUT_RAD)
    _check(result, "still no contact", _contacts(rig) == 0)
    return with_detail(
        result,
        f"jaw {start_mm:.0f} mm from the frame, stopped at {stopped_mm:.0f} mm",
        f"the backend saw {seen.get('bodies')} at {seen.get('distance_mm')} mm",
        f"backed out {np.degrees(backed):.1f} deg",
    )


def contact_over_can(rig: FaultRig) -> Result:
    """No backend: the emulator's world alone stops the jaw at the frame."""
    driver, truth = CanDriver(rig.rig.open_client()), TruthRecorder(rig.harness)
    with truth, driver:
        driver.enable()
        before = _contacts(rig)
        driver.command = MotionCommand(INTO_THE_FRAME)
        began = _wait_for_contact(rig, before, CONTACT_WAIT_S)
        time.sleep(OBSERVE_S)  # still pushing into it
        world = rig.harness.truth()["world"]
        t0 = began["time_s"] if began else float("inf")
        blocks = began["detail"]["blocks"] if began else []
        checks = {
            "one contact began, of the jaw or wrist with the frame": began is not None
            and began["detail"]["bodies"][0] in JAW_AND_WRIST
            and began["detail"]["bodies"][1] == "rov_frame",
            "it blocks the wrist pitching on (J4+)": "J4+" in blocks,
            "counted once": world["contacts_begun"] - before == 1,
        }
        result = judge(truth, t0, None, None, checks, moving_at_t0=began is not None)
        stopped = truth.latest().q
        driver.command = MotionCommand(OUT_OF_IT)
        time.sleep(BACK_OUT_S)
        driver.command = ZERO
        backed = stopped[WRIST_PITCH] - truth.latest().q[WRIST_PITCH]
        ended = [c for c in rig.harness.truth()["world"]["contacts"] if "rov_frame" in c["bodies"]]
    _check(result, "backing out allowed", backed > BACKED_OUT_RAD)
    _check(result, "the contact ended", not ended)
    depth = max(0.0, -began["detail"]["distance_mm"]) if began else float("nan")
    return with_detail(result, f"{blocks} blocked, {depth:.1f} mm deep at first touch")


def goal_behind_bucket(rig: FaultRig) -> Result:
    pose = _object_pose_of_goal(_default_orientation(GOAL_PAST_THE_BUCKET_WALL_M))
    bucket = {s.name for s in bucket_solids(SITE.bucket)}
    return _refused(rig, pose, lambda bodies: bodies[1] in bucket, "a wall of the bucket")


def goal_under_seabed(rig: FaultRig) -> Result:
    goal = _kinematics().fk(np.radians(DOWNWARD_DEG))
    goal[:3, 3] = GOAL_UNDER_THE_SEABED_M
    return _refused(rig, _object_pose_of_goal(goal), lambda b: b[1] == "seabed", "the seabed")


def folded_wrist_goal(rig: FaultRig) -> Result:
    arm = {c.link for c in load_robot().collisions}
    goal = _kinematics().fk(np.radians(FOLDED_WRIST_DEG))
    return _refused(
        rig,
        _object_pose_of_goal(goal),
        lambda b: set(b) <= arm,
        "two of the arm's own solids",
        FOLDED_TAP_LENGTH_M,
    )


def _refused(
    rig: FaultRig,
    object_pose: np.ndarray,
    names: Callable[[list[str]], bool],
    what: str,
    tap_length_m: float | None = None,
) -> Result:
    """An assisted goal in front of ``object_pose`` (ideal taps of it, as the page sends
    them, X and Y ``tap_length_m`` along its axes, else the usual 0.2 m): `POST /plan` must
    refuse it as a collision naming ``what``, before any motion."""
    from ..scenes import TAP_AXIS_LENGTH_M, ideal_taps, taps_json  # OpenCV, only where needed

    api, truth = rig.api(), TruthRecorder(rig.harness)
    length = TAP_AXIS_LENGTH_M if tap_length_m is None else tap_length_m
    taps = ideal_taps(load_section("cameras", Cameras), object_pose, axis_length_m=length)
    with truth:
        api.enable()
        api.ok("PUT", "/mode", {"mode": "assist"})
        api.ok("POST", "/targets", taps_json(taps))
        asked = time.monotonic()
        response = api.call("POST", "/plan", {})
        answered = time.monotonic()
        time.sleep(OBSERVE_S)
        state = api.state()
        t0 = rig.harness.emulator_time(asked)
        travel = truth.travel_after(t0)
        rate = truth.rate_hz(t0 - 1.0, t0 + OBSERVE_S)
    api.ok("PUT", "/mode", {"mode": "teleop"})
    api.close()
    reply = response.json()
    collision = reply.get("collision") or {}
    bodies = collision.get("bodies") or ["?", "?"]
    checks = {
        "refused as a collision (422)": response.status_code == 422
        and reply.get("error") == "collision",
        f"names {what}": names(bodies),
        "both solids in the answer's text": all(b in reply.get("detail", "") for b in bodies),
        "no plan pending": not state["pending_plan"],
        "the arm did not move": travel <= 1e-4,
        "no contact in the truth": _contacts(rig) == 0,
    }
    failed = [name for name, ok in checks.items() if not ok]
    detail = f"{bodies[0]} / {bodies[1]} at {collision.get('clearance_mm')} mm"
    if failed:
        detail = "; ".join([*failed, detail, reply.get("detail", "")[:120]])
    return Result(not failed, (answered - asked) * 1000, None, travel, detail, None, rate)


def _check(result: Result, what: str, ok: bool) -> None:
    if not ok:
        result.passed = False
        result.detail = "; ".join(d for d in (result.detail, f"not {what}") if d)


def _contacts(rig: FaultRig) -> int:
    return rig.harness.truth()["world"]["contacts_begun"]


def _nearest_mm(rig: FaultRig, solid: str) -> float:
    """How near the jaw and wrist are to ``solid`` now, by the world's distances."""
    nearest = rig.harness.clearance(count=100)["nearest"]
    return min(
        n["distance_mm"]
        for n in nearest
        if n["bodies"][1] == solid and n["bodies"][0] in JAW_AND_WRIST
    )


def _wait_for_contact(rig: FaultRig, before: int, timeout: float) -> dict | None:
    """The world's first `contact_began` event after ``before`` contacts, if one comes."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if _contacts(rig) > before:
            events = rig.harness.events()
            return next(e for e in reversed(events) if e["kind"] == "contact_began")
        time.sleep(0.05)
    return None


def _kinematics() -> ArmKinematics:
    return ArmKinematics.from_urdf(load_robot())


def _default_orientation(position_m: tuple[float, float, float]) -> np.ndarray:
    from ..scenes import DEFAULT_OBJECT

    goal = DEFAULT_OBJECT.copy()
    goal[:3, 3] = position_m
    return goal


def _object_pose_of_goal(goal: np.ndarray) -> np.ndarray:
    """The object whose eq. 6 goal is ``goal``: the approach offset on along its x."""
    pose = goal.copy()
    pose[:3, 3] = goal[:3, 3] + OFFSET_M * goal[:3, 0]
    return pose


COLLISION_CASES = [
    Case(
        "contact-over-can",
        "the wrist pitched up over CAN, no backend: the jaw driven onto the ROV's frame",
        "the emulator's world stops the joint at the contact (one contact, J4+ blocked) and"
        " holds it while the command pushes on; backing out is free",
        "near-frame-can",
        contact_over_can,
    ),
    Case(
        "jog-into-rov-frame",
        "a tele-operated jog pitching the wrist up, the jaw onto the ROV's frame, for 10 s",
        f"slowed and stopped >= {STOP_MM:.0f} mm short of the frame, 0 contacts in the truth;"
        " backing out allowed",
        "near-frame",
        jog_into_rov_frame,
    ),
    Case(
        "goal-behind-bucket",
        "an assisted goal past the bucket's -y wall (ideal taps)",
        "POST /plan refused (422 collision) naming the jaw and the wall; nothing moves; 0 contacts",
        "backend",
        goal_behind_bucket,
        quick=True,
    ),
    Case(
        "goal-under-seabed",
        "an assisted goal 10 mm under the seabed, the jaw pitched 40 deg down (ideal taps)",
        "POST /plan refused (422 collision) naming the seabed; nothing moves; 0 contacts",
        "backend",
        goal_under_seabed,
        quick=True,
    ),
    Case(
        "folded-wrist-goal",
        "an assisted goal whose posture folds the wrist back onto the forearm (ideal taps)",
        "POST /plan refused (422 collision) naming two of the arm's solids; nothing moves;"
        " 0 contacts",
        "backend",
        folded_wrist_goal,
        quick=True,
    ),
]
