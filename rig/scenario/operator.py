"""The scripted operator: what a person at the touch screen does, through the public REST
API only (docs/api.md), never the simulation truth.

It reads the arm as the page shows it (GET /state), moves it with the master's joint
velocities (POST /teleop at `TELEOP_HZ`, inside the 0.3 s deadman), jogs joints, steers the
jaw in Cartesian space and holds the jaw's and the tool's valves until the gripper reports
the end. Where to go is given to it (the task knows the scene, as the operator's eyes
would); how well it gets there is up to it and the arm.

A latched fault (stale feedback on a starved machine, a controller watchdog) is met as an
operator meets it: press Enable and carry on from where the arm is, at most `MAX_RECOVERIES`
times per run; every recovery is reported (a run's times include them).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np

from backend.config import BackendConfig
from backend.kinematics import ArmKinematics, axis_angle_error
from protocol.timing import wait_until

TELEOP_HZ = 20.0
JOG_GAIN = 1.5  # 1/s near the target: ~35 deg phase margin with 0.25 s lag + 0.4 s latency
# Braking before the target as a person does (speed ~ sqrt(2 a e)): 60 % of the backend's
# default acceleration limits, so the operator stops the joint, not the limiter.
JOG_DECEL_RAD_S2 = 0.6 * np.array(BackendConfig().accel_limit_rad_s2)
JOG_TOLERANCE_RAD = 0.003  # 6 mm at the 2 m reach: far inside the grasp tolerances
JOG_MIN_RAD_S = 0.006  # a floor so a jog ends in finite time; overshoot ~ floor x latency
CART_GAIN = 1.5  # 1/s, on the position and the rotation error
CART_M = (0.003, 0.05, 0.002)  # linear speed floor, ceiling (m/s) and the tolerance (m)
CART_RAD = (math.radians(0.3), math.radians(8.0), math.radians(0.5))  # the same in rad
DAMPING = 0.01  # of the Jacobian pseudo-inverse, against a near-singular wrist
REST_RAD_S = 0.005  # every joint slower than this: the arm is at rest
MAX_RECOVERIES, ENABLE_ATTEMPTS = 60, 10


class OperatorError(RuntimeError):
    """The operator cannot go on; the message is the run's failure reason."""


class ApiError(OperatorError):
    def __init__(self, method: str, path: str, status: int, body: dict) -> None:
        self.status, self.kind = status, body.get("error", "")
        self.detail = body.get("detail", "")
        super().__init__(f"{method} {path} -> {status} {self.kind}: {self.detail}")


class Operator:
    def __init__(
        self,
        api_url: str,
        token: str,
        speed_fraction: float,
        deadline: float,
        progress: Callable[[str], None] = lambda text: None,
    ) -> None:
        url, headers = f"{api_url.rstrip('/')}/api/v1", {"Authorization": f"Bearer {token}"}
        self.http = httpx.Client(base_url=url, headers=headers, timeout=30.0)
        self.progress, self.deadline = progress, deadline
        self.kinematics = ArmKinematics.from_urdf()
        self.speed_limits = speed_fraction * self.kinematics.velocity_limits
        self.api_errors: list[str] = []
        self.recoveries: list[str] = []
        self.latencies_s: list[float] = []

    # -- the API ------------------------------------------------------------------------------
    def call(
        self, method: str, path: str, body: dict | None = None, http: httpx.Client | None = None
    ) -> Any:
        started = time.monotonic()
        response = (http or self.http).request(method, path, json=body)
        self.latencies_s.append(time.monotonic() - started)
        if response.status_code >= 400:
            is_json = response.headers.get("content-type", "").startswith("application/json")
            problem = response.json() if is_json else {"detail": response.text[:200]}
            error = ApiError(method, path, response.status_code, problem)
            self.api_errors.append(str(error))
            raise error
        return response.json()

    def state(self) -> dict:
        return self.call("GET", "/state")

    def joints(self, state: dict) -> np.ndarray:
        return np.array([j["position_rad"] for j in state["joints"]], dtype=float)

    def at_rest(self, state: dict) -> bool:
        return all(abs(j["velocity_rad_s"] or 0.0) < REST_RAD_S for j in state["joints"])

    def zero_velocities(self) -> dict:
        """A tele-operation body that commands every joint to stand still."""
        return {"velocities_rad_s": [0.0] * self.kinematics.n}

    def wait_for(self, predicate: Callable[[dict], bool], timeout: float, what: str) -> dict:
        """Poll the state until ``predicate`` holds; OperatorError after ``timeout`` s."""
        last: dict = {}

        def met() -> bool:
            last.update(self.state())
            return predicate(last)

        if wait_until(met, min(timeout, self.deadline - time.monotonic()), poll_s=0.1):
            return last
        hint = f"fault: {last['fault']}; hint: {last['hint']}"
        raise OperatorError(f"gave up waiting for {what} after {timeout:.0f} s ({hint})")

    # -- getting ready, and back after a fault ------------------------------------------------
    def take_control(self) -> None:
        self.wait_for(lambda s: s["link"]["status"] == "ok", 60.0, "fresh feedback")
        self.call("POST", "/control/acquire")
        self.enable()
        self.set_mode("teleop")

    def enable(self) -> None:
        """Press Enable, again while the link is stale or the controller is slow to answer."""
        for _ in range(ENABLE_ATTEMPTS):
            self.wait_for(lambda s: s["link"]["status"] == "ok", 15.0, "fresh feedback")
            try:
                self.call("POST", "/enable")
                return
            except ApiError as exc:
                if exc.kind not in ("bus_fault", "not_ready"):
                    raise
                time.sleep(0.5)  # and press it again
        raise OperatorError(f"Enable failed {ENABLE_ATTEMPTS} times: {self.api_errors[-1]}")

    def ready(self, state: dict) -> bool:
        """Whether the arm takes motion commands: fresh feedback, enabled, no fault."""
        enabled = (state["controller"] or {}).get("state") == "ENABLED"
        return enabled and state["link"]["status"] == "ok" and state["fault"] is None

    def set_mode(self, mode: str) -> None:
        self.call("PUT", "/mode", {"mode": mode})

    def ensure_ready(self, state: dict | None = None) -> dict:
        """The state once the arm can be commanded: waits out a stale link and presses
        Enable after a latched fault (a recovery), as the page's hint says."""
        state = state or self.state()
        if state["link"]["status"] != "ok":
            state = self.wait_for(lambda s: s["link"]["status"] == "ok", 15.0, "fresh feedback")
        if self.ready(state):
            return state
        controller = (state["controller"] or {}).get("state")
        if len(self.recoveries) >= MAX_RECOVERIES:
            raise OperatorError(f"fault after {MAX_RECOVERIES} recoveries: {state['fault']}")
        self.recoveries.append(str(state["fault"] or f"controller {controller}"))
        self.progress(f"recovering: {self.recoveries[-1]}; pressing Enable")
        self.enable()
        return self.state()

    # -- the master device --------------------------------------------------------------------
    def teleop_loop(
        self, command: Callable[[dict], dict | None], timeout: float, what: str
    ) -> dict:
        """Tele-operate with what ``command(state)`` says until it says None, then wait until
        the deadman has ended the tele-operation and the arm is at rest. The master streams
        the present command at `TELEOP_HZ` from a thread of its own, as a hand on a master
        device does, however slowly the state comes back (a busy machine: 100s of ms)."""
        end = min(time.monotonic() + timeout, self.deadline)
        present: list[dict | None] = [None]
        stop = threading.Event()
        master = threading.Thread(target=self._master, args=(present, stop), daemon=True)
        master.start()
        try:
            while True:
                tick = time.monotonic()
                if tick > end:
                    raise OperatorError(f"gave up {what} after {timeout:.0f} s")
                state = self.state()
                if not self.ready(state):
                    present[0] = None  # nothing resumes by itself after the Enable
                    state = self.ensure_ready(state)
                body = command(state)
                if body is None:
                    break
                if present[0] is None:  # the first of a new command: at once, and timed
                    self._teleop(self.http, {"jaw": "stop", "tool": "stop"} | body)
                present[0] = {"jaw": "stop", "tool": "stop"} | body
                time.sleep(max(0.0, 1.0 / TELEOP_HZ - (time.monotonic() - tick)))
        finally:
            present[0] = None
            stop.set()
            master.join(timeout=5.0)
        self._teleop(self.http, self.zero_velocities())  # let go: zero, not the last
        return self.wait_for(
            lambda s: s["activity"] == "hold" and self.at_rest(s), 30.0, f"rest after {what}"
        )

    def _master(self, present: list[dict | None], stop: threading.Event) -> None:
        http = httpx.Client(base_url=self.http.base_url, headers=self.http.headers, timeout=30.0)
        with http:
            while not stop.is_set():
                tick = time.monotonic()
                if present[0] is not None:
                    self._teleop(http, present[0])
                stop.wait(max(0.0, 1.0 / TELEOP_HZ - (time.monotonic() - tick)))

    def _teleop(self, http: httpx.Client, body: dict) -> None:
        try:
            self.call("POST", "/teleop", body, http)
        except ApiError as exc:  # stale, or faulted: the operator's loop sees to it
            if exc.kind not in ("bus_fault", "not_ready"):
                self.progress(f"tele-operation refused: {exc}")

    def jog_joints_to(
        self,
        target: np.ndarray,
        one_at_a_time: bool,
        what: str,
        order: tuple[int, ...] | None = None,
    ) -> dict:
        """Joint-space jogs to ``target`` (rad): one joint after the other in ``order``
        (0-based; default base to wrist), as the paper's operators do with the master, or
        all together (a posture the assisted operator knows); each a braking P loop on the
        measured angle."""
        target = np.asarray(target, dtype=float)
        every_joint = list(range(self.kinematics.n))
        order = every_joint if order is None else order
        groups = [[i] for i in order] if one_at_a_time else [every_joint]
        state = self.state()
        for joints in groups:
            error = self._joint_error(target, self.joints(state))[joints]
            if np.all(np.abs(error) < JOG_TOLERANCE_RAD):
                continue
            seconds = float(np.max(np.abs(error) / self.speed_limits[joints]))
            state = self.teleop_loop(
                lambda s, js=joints: self._jog_command(target, s, js),
                5.0 * seconds + 60.0,
                f"{what} (joint {'s' if len(joints) > 1 else ''}{joints[0] + 1})",
            )
        return state

    def _joint_error(self, target: np.ndarray, q: np.ndarray) -> np.ndarray:
        error = target - q
        roll = self.kinematics.continuous
        error[roll] = (error[roll] + math.pi) % (2 * math.pi) - math.pi
        return error

    def _jog_command(self, target: np.ndarray, state: dict, joints: list[int]) -> dict | None:
        error = self._joint_error(target, self.joints(state))
        if np.all(np.abs(error[joints]) < JOG_TOLERANCE_RAD) and self.at_rest(state):
            return None  # at rest inside: passing through the window at speed is no arrival
        v = np.zeros(self.kinematics.n)
        for i in joints:
            if abs(error[i]) >= JOG_TOLERANCE_RAD:
                braking = math.sqrt(2 * JOG_DECEL_RAD_S2[i] * abs(error[i]))
                speed = min(self.speed_limits[i], braking, JOG_GAIN * abs(error[i]))
                speed = max(JOG_MIN_RAD_S, speed)
                v[i] = math.copysign(speed, error[i])
        return {"velocities_rad_s": v.tolist()}

    def cartesian_approach(self, goal: np.ndarray, what: str) -> dict:
        """Fine positioning: the TCP straight to ``goal`` (4x4, base frame), by joint
        velocities from the damped pseudo-inverse of the Jacobian at the measured joints
        (a resolved-rate master: the operator steers the jaw, not the joints)."""
        start = self.kinematics.fk(self.joints(self.state()))
        distance = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
        return self.teleop_loop(
            lambda s: self._cartesian_command(goal, s), distance / CART_M[0] / 4 + 40.0, what
        )

    def _cartesian_command(self, goal: np.ndarray, state: dict) -> dict | None:
        q = self.joints(state)
        pose, jacobian = self.kinematics.fk_and_jacobian(q)
        dp = goal[:3, 3] - pose[:3, 3]
        dr = axis_angle_error(goal[:3, :3], pose[:3, :3])
        if (
            np.linalg.norm(dp) < CART_M[2]
            and np.linalg.norm(dr) < CART_RAD[2]
            and self.at_rest(state)
        ):
            return None
        twist = np.concatenate([_clipped(dp, *CART_M), _clipped(dr, *CART_RAD)])
        jjt = jacobian @ jacobian.T + DAMPING**2 * np.eye(6)
        qdot = jacobian.T @ np.linalg.solve(jjt, twist)
        scale = float(np.max(np.abs(qdot) / self.speed_limits))
        if scale > 1.0:
            qdot /= scale  # the same direction, slower: the jaw keeps its straight line
        return {"velocities_rad_s": qdot.tolist()}

    def valve(self, which: str, command: str, done: tuple[str, ...], timeout: float = 30.0):
        """Hold the jaw's or the tool's valve until the gripper's state is in ``done``;
        (the time of the first command, monotonic s; the final state name)."""
        first: list[float] = []

        def hold(state: dict) -> dict | None:
            if state["gripper"][f"{which}_state"] in done:
                return None
            if not first:
                first.append(time.monotonic())
            return self.zero_velocities() | {which: command}

        self.set_mode("teleop")
        state = self.teleop_loop(hold, timeout, f"{which} {command}")
        return (first[0] if first else time.monotonic()), state["gripper"][f"{which}_state"]


def _clipped(error: np.ndarray, low: float, high: float, tolerance: float) -> np.ndarray:
    """``CART_GAIN x error`` with its length held within [low, high]; zero within half the
    tolerance (the floor would only dither there while the other part converges)."""
    norm = float(np.linalg.norm(error))
    if norm < tolerance / 2:
        return np.zeros_like(error)
    return error * (min(high, max(low, CART_GAIN * norm)) / norm)
