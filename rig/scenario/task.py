"""The cable gripping task of paper Sec. 5, done by the scripted operator in either mode.

Three steps, each ended by the operator's own switch event (the moment it first commands
the valve, as the paper's times are read off the operator's switches):

1. approaching — initial posture -> in front of the tool's handle; ends at jaw open;
2. seizing — fine positioning onto the handle; ends at jaw close;
3. displacing — carry the seized tool to the cable, place it; ends at tool close.

Assisted: the two gross motions (to the handle, to the cable) are taps -> estimate -> plan
-> go; the rest is tele-operation, the fine positioning a resolved-rate one. Conventional:
everything is tele-operated joint by joint, as the paper's operators do with the master.

Where things are comes from the emulator's truth (the operator's eyes on the cameras); what
the arm does is commanded through the API only.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import httpx
import numpy as np
from scipy.spatial.transform import Rotation

from backend.config import BackendConfig
from backend.ik import WdlsSolver
from emulator.faults import KINDS
from emulator.world.config import SceneConfig
from emulator.world.tasks import cable_grip_tcp_pose, handle_grasp_pose
from protocol.bearer import bus_authorization
from protocol.cameras import Cameras

from ..scenes import ideal_taps, taps_json
from .model import OperatorPostures, Scenario
from .operator import MAX_RECOVERIES, ApiError, Operator, OperatorError

FINE_STEPS_M = (0.1, 0.07, 0.05, 0.035, 0.02, 0.01, 0.0)  # the conventional stops on the way in
TAP_ATTEMPTS = 3  # a refused estimate or plan is tapped again, as an operator would
IK_MARGIN_RAD = math.radians(1.0)  # jog targets stay this far inside the soft limits


class Harness:
    """The emulator's test-harness endpoint (simulation truth; never the backend's)."""

    def __init__(self, url: str) -> None:
        headers = bus_authorization()
        self.http = httpx.Client(base_url=url.rstrip("/"), headers=headers, timeout=15.0)

    def call(self, method: str, path: str, body: dict | None = None) -> Any:
        response = self.http.request(method, path, json=body)
        if response.status_code >= 400:
            raise OperatorError(f"harness {method} {path}: {response.status_code} {response.text}")
        return response.json()

    def truth(self) -> dict:
        return self.call("GET", "/truth")


@dataclass
class Task:
    """One run of the task: the operator, the eyes (harness), the scene, and what it saw."""

    operator: Operator
    harness: Harness
    scenario: Scenario
    scene: SceneConfig
    backend: BackendConfig
    cameras: Cameras
    """The cameras as they are (the rig's), which the images come from."""
    postures: OperatorPostures
    switches: dict[str, float] = field(default_factory=dict)
    """Step name -> the monotonic time of the switch that ended it."""
    gross_motions: list[dict] = field(default_factory=list)
    trial: dict | None = None
    started_wall: float | None = None

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.scenario.seed)
        self.assisted = self.scenario.mode == "assisted"
        self.stand_off_m = self.backend.assist.approach_offset_mm / 1000
        self.margin_rad = math.radians(self.backend.soft_limit_margin_deg) + IK_MARGIN_RAD
        self.solver = WdlsSolver(self.operator.kinematics)

    def run(self) -> dict[str, float]:
        """The three steps; their durations in s, from the operator's switch events."""
        op = self.operator
        op.take_control()
        self.trial = self._start_trial()
        self._inject_faults()
        started = time.monotonic()
        self.started_wall = time.time()
        tool_pose = np.array(self.harness.truth()["world"]["tool"]["pose"])
        grasp = handle_grasp_pose(self.scene, tool_pose)
        self._step("approaching: to the ready posture")
        ready = np.radians(self.postures.ready_posture_deg)
        order = tuple(joint - 1 for joint in self.postures.ready_order)
        op.jog_joints_to(ready, not self.assisted, "jogging to the ready posture", order)
        self._gross_motion(grasp, grasp, "to the handle", order)
        self.switches["approaching"], _ = op.valve("jaw", "open", ("OPEN",))
        self._step("seizing: fine positioning on the handle")
        self._fine(grasp, "onto the handle")
        self.switches["seizing"], jaw = op.valve("jaw", "close", ("BLOCKED", "CLOSED"))
        world = self.harness.truth()["world"]
        if jaw != "BLOCKED" or not world["seized"]:
            raise OperatorError(f"the jaw closed ({jaw}) without seizing the tool's handle")
        self._step("displacing: carrying the tool to the cable")
        op.call("PUT", "/tool-possession", {"holding_tool": True})
        cable = cable_grip_tcp_pose(
            self.scene, self.scenario.cable_point, tool_in_tcp=np.array(world["tool_in_tcp"])
        )
        carry = np.radians(self.postures.carry_posture_deg)
        lift = tuple(joint - 1 for joint in self.postures.lift_order)
        op.jog_joints_to(carry, not self.assisted, "lifting to the carry posture", lift)
        self._gross_motion(cable, self.cable_object_frame(cable), "to the cable")
        self._fine(cable, "onto the cable")
        self.switches["displacing"], tool = op.valve("tool", "close", ("BLOCKED", "CLOSED"))
        if tool != "BLOCKED":
            raise OperatorError(f"the tool closed ({tool}) on nothing: the cable is not gripped")
        self._step("done: the tool is closed on the cable")
        ends = [started] + [self.switches[k] for k in ("approaching", "seizing", "displacing")]
        names = ("approaching", "seizing", "displacing")
        return {
            name: round(b - a, 2) for name, a, b in zip(names, ends[:-1], ends[1:], strict=True)
        }

    def cable_object_frame(self, grip_tcp: np.ndarray) -> np.ndarray:
        """The frame the operator taps on the cable: the TCP's grip pose moved forward along
        its approach (x) by the tool length the backend assumes (T_tool of eq. 5).

        Holding the tool, the backend's goal is T* - (T_O + T_tool) x (eqs. 5-6); with T*
        here that is the grip pose backed off by T_O, the same stand-off as for the
        handle. For a seize exactly at the handle's grasp pose, the seized tool's jaws sit
        ``tool.length_mm`` beyond the TCP along x (emulator/world/tasks.py), so with the
        backend's tool length equal to the tool's, T is the cable point itself; the
        fingers' centring at the seize moves it by the seize offset (a few mm), which is
        the error an operator's taps on the cable would leave to the fine positioning."""
        frame = grip_tcp.copy()
        frame[:3, 3] += self.backend.assist.tool_length_mm / 1000 * grip_tcp[:3, 0]
        return frame

    # -- the parts ---------------------------------------------------------------------------
    def _step(self, text: str) -> None:
        self.operator.progress(text)

    def _start_trial(self) -> dict:
        """Tell the backend a trial starts (POST /trials/start), where it has that route."""
        body = {
            "operator": self.scenario.operator,
            "set_index": self.scenario.set_index,
            "mode": self.scenario.mode,
            "source": "runner",
        }
        try:
            return {"recorded": True, "answer": self.operator.call("POST", "/trials/start", body)}
        except ApiError as exc:
            if exc.status in (404, 405):  # no such route (yet): nothing to record
                self.operator.api_errors.pop()
                return {"recorded": False, "reason": f"POST /trials/start answered {exc.status}"}
            return {"recorded": False, "reason": str(exc)}

    def close_trial(self, reason: str | None) -> None:
        """Abort the backend's trial after a failure; keep its record (its own step times,
        from the same switch commands) in the report either way."""
        if not (self.trial and self.trial["recorded"]):
            return
        trial_id = self.trial["answer"]["id"]
        with contextlib.suppress(OperatorError, httpx.HTTPError):
            if reason is not None:
                self.operator.call("POST", "/trials/abort", {"reason": reason[:500]})
            trials = self.operator.call("GET", "/trials")
            self.trial["final"] = next((t for t in trials if t["id"] == trial_id), None)

    def _inject_faults(self) -> None:
        """The scenario's faults, START counted from now (the emulator counts from its own
        start, which lies a variable start-up time back); boot-delay went to the sim."""
        now_s = float(self.harness.truth()["time_s"])
        for spec in self.scenario.fault_specs():
            if spec.kind == "boot-delay":
                continue
            text = spec.kind + ("" if KINDS[spec.kind] is None else f"={spec.value:g}")
            text += f"@{now_s + spec.start_s:.3f}"
            if math.isfinite(spec.duration_s):
                text += f"+{spec.duration_s:g}"
            self.harness.call("POST", "/faults", {"spec": text})
            self._step(f"fault injected: {text}")

    def _gross_motion(
        self,
        grip_tcp: np.ndarray,
        object_frame: np.ndarray,
        what: str,
        order: tuple[int, ...] | None = None,
    ) -> None:
        """To the stand-off ``T_O`` in front of ``grip_tcp`` (the TCP pose of the grip):
        assisted by taps on ``object_frame``, or jogged joint by joint (in ``order``) to its
        IK solution."""
        stand_off = backed_off(grip_tcp, self.stand_off_m)
        if not self.assisted:
            goal = self._ik(stand_off, what)
            self.operator.jog_joints_to(goal, True, f"jogging {what}", order)
            return
        op = self.operator
        for attempt in range(1, TAP_ATTEMPTS + 1):
            self._step(f"tapping T, X, Y {what} (attempt {attempt})")
            taps = self._taps(object_frame)
            try:
                target = op.call("POST", "/targets", taps)
                state = self._assisted_motion(f"assisted motion {what}")
            except ApiError as exc:
                if exc.kind not in ("unreachable", "degenerate_taps") or attempt == TAP_ATTEMPTS:
                    raise
                self._step(f"refused ({exc.detail}); tapping again")
                continue
            self.gross_motions.append(
                {
                    "what": what,
                    "attempts": attempt,
                    "estimate_error": pose_error(object_frame, target),
                    "ray_gap_mm": target["ray_gap_mm"],
                    "result": state["last_result"],
                }
            )
            return

    def _taps(self, pose: np.ndarray) -> dict:
        """Six taps on the object frame ``pose`` (T, X, Y in both views: its projections,
        with noise); each must lie in its image (a real frame's, with video)."""
        taps = ideal_taps(self.cameras, pose, self.scenario.tap_noise_px, self.rng)
        for side, points in taps.items():
            width, height = getattr(self.cameras, side).width, getattr(self.cameras, side).height
            if self.scenario.video:
                response = self.operator.http.get(f"/cameras/{side}/frame.jpg")
                response.raise_for_status()
                image = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_COLOR)
                height, width = image.shape[:2]
            off = [k for k, (u, v) in points.items() if not (0 <= u + 0.5 < width)]
            off += [k for k, (u, v) in points.items() if not (0 <= v + 0.5 < height)]
            if off:
                raise OperatorError(f"taps {', '.join(off).upper()} are off the {side} image")
        return taps_json(taps)

    def _assisted_motion(self, what: str) -> dict:
        """Plan to the current target (the preview), go, and wait until the arm holds the
        goal; planned again from where the arm is after a stale link or a recovery."""
        op = self.operator
        for _ in range(MAX_RECOVERIES):
            op.ensure_ready()
            op.set_mode("assist")
            try:
                preview = op.call("POST", "/plan")
                op.progress(f"{what}: planned {preview['duration_s']:.1f} s, going")
                op.call("POST", "/go", {"plan_id": preview["plan_id"]})
            except ApiError as exc:
                if exc.kind in ("bus_fault", "not_ready"):  # stale, faulted, or moved
                    continue
                raise
            state = op.wait_for(
                lambda s: s["activity"] == "hold" or s["fault"] is not None,
                3.0 * preview["duration_s"] + 60.0,
                f"the end of the assisted motion ({what})",
            )
            if state["fault"] is None:
                return state
        raise OperatorError(f"{what}: no assisted motion got through: {op.api_errors[-1:]}")

    def _fine(self, grip_tcp: np.ndarray, what: str) -> None:
        op = self.operator
        if self.assisted:
            op.set_mode("teleop")
            op.cartesian_approach(grip_tcp, f"fine positioning {what}")
        else:  # joint by joint, inching along the approach: one long joint-by-joint move
            # would sweep the open fingers across the tool's body or the cable
            for distance_m in FINE_STEPS_M:
                goal = backed_off(grip_tcp, distance_m)
                op.jog_joints_to(self._ik(goal, what), True, f"jogging {what}")

    def _ik(self, goal: np.ndarray, what: str) -> np.ndarray:
        """The joint angles the conventional operator aims for, near the present ones."""
        q = self.operator.joints(self.operator.state())
        result = self.solver.solve(goal, q, limit_margin_rad=self.margin_rad)
        if not result.success:
            raise OperatorError(f"no joint solution {what}: {result.reason}")
        return result.q


def backed_off(pose: np.ndarray, distance_m: float) -> np.ndarray:
    """``pose`` moved back along its approach axis (x) by ``distance_m`` (paper eq. 6)."""
    out = pose.copy()
    out[:3, 3] -= distance_m * pose[:3, 0]
    return out


def pose_error(true_pose: np.ndarray, target: dict) -> dict:
    """The estimate's error against the tapped frame: position mm, rotation deg."""
    position = np.asarray(target["position_m"]) - true_pose[:3, 3]
    rotation = Rotation.from_matrix(true_pose[:3, :3].T @ np.asarray(target["rotation"]))
    return {
        "position_mm": round(float(np.linalg.norm(position)) * 1000, 1),
        "rotation_deg": round(math.degrees(rotation.magnitude()), 2),
    }
