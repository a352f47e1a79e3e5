"""The hydraulic joints against analytic oracles, and the hard stops under random use."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from emulator.config import EmulatorConfig, Hydraulics, Resolver
from emulator.plant import Plant
from protocol.urdf import load_robot

DT = 0.001
ROBOT = load_robot()
LIMITS = [(j.lower, j.upper) for j in ROBOT.arm_joints]
V_MAX = np.array([j.velocity for j in ROBOT.arm_joints])


def plant(**overrides) -> Plant:
    return Plant(ROBOT, EmulatorConfig(**overrides), np.random.default_rng(0))


def run(p: Plant, command, seconds: float, t0: float = 0.0) -> float:
    p.command(np.asarray(command, dtype=float))
    t = t0
    for _ in range(round(seconds / DT)):
        t += DT
        p.step(t, DT)
    return t


def test_small_step_follows_the_first_order_lag():
    """Below the acceleration limit the response is v(t) = v_cmd (1 - exp(-t / tau))."""
    cfg = EmulatorConfig(hydraulics=Hydraulics(deadband=0.0, accel_limit_rad_s2=[100.0] * 6))
    p = Plant(ROBOT, cfg, np.random.default_rng(0))
    v_cmd = 0.05
    tau = cfg.hydraulics.tau_s[0]
    for t_check in (0.5 * tau, tau, 3 * tau):
        p = Plant(ROBOT, cfg, np.random.default_rng(0))
        run(p, [v_cmd, 0, 0, 0, 0, 0], t_check)
        expected = v_cmd * (1 - math.exp(-t_check / tau))
        assert math.isclose(p.v[0], expected, rel_tol=1e-9)  # integrated in closed form


def test_saturated_then_exponential_in_closed_form_whatever_the_step():
    """A demand beyond a_max * tau: constant acceleration until the error is a_max * tau,
    then the exponential; any step length (1 ms, ragged, one go) gives that trajectory."""
    cfg = EmulatorConfig(hydraulics=Hydraulics(deadband=0.0))
    tau, a = cfg.hydraulics.tau_s[0], cfg.hydraulics.accel_limit_rad_s2[0]
    c = 0.25
    assert c > a * tau and c <= V_MAX[0]
    t1 = (c - a * tau) / a

    def closed(t: float) -> tuple[float, float]:
        if t <= t1:
            return a * t, a * t * t / 2
        d = t - t1
        decay = math.exp(-d / tau)
        return c - a * tau * decay, a * t1 * t1 / 2 + c * d - a * tau * tau * (1 - decay)

    rng = np.random.default_rng(5)
    for steps in (np.full(600, DT), rng.uniform(1e-5, 0.02, 80), np.array([0.6])):
        p = Plant(ROBOT, cfg, np.random.default_rng(0))
        q0 = p.q[0]
        p.command(np.array([c, 0, 0, 0, 0, 0]))
        t = 0.0
        for dt in steps[np.cumsum(steps) <= 0.6 + 1e-12]:
            t += dt
            p.step(t, dt)
        v, q = closed(t)
        assert abs(p.v[0] - v) < 1e-12 and abs(p.q[0] - q0 - q) < 1e-12


def test_acceleration_is_saturated():
    p = plant()
    a_max = p.a_max[0]
    run(p, [V_MAX[0], 0, 0, 0, 0, 0], 0.1)
    assert p.v[0] <= a_max * 0.1 + 1e-12
    assert p.v[0] > 0.9 * a_max * 0.1  # and the limit, not the lag, is what binds


def test_commands_inside_the_deadband_do_not_move():
    p = plant()
    q0 = p.q.copy()
    run(p, 0.9 * p.deadband, 1.0)
    assert np.array_equal(p.q, q0)


def test_stop_ramp_brings_full_speed_to_rest_within_the_ramp():
    p = plant()
    # Saturated demands, directions chosen to stay off the hard stops for 2 s.
    t = run(p, V_MAX * [1, 1, 1, -1, 1, 1], 2.0)
    assert np.all(np.abs(p.v) > 0.5 * V_MAX)
    ramp = 0.2
    p.stop(t, ramp)
    for _ in range(round(ramp / DT)):
        previous = np.abs(p.v)
        t += DT
        p.step(t, DT)
        assert np.all(np.abs(p.v) <= previous + 1e-15), "a stop ramp must never speed up"
    assert not p.v.any()


commands = st.lists(
    st.tuples(
        st.lists(st.floats(-1.5, 1.5), min_size=6, max_size=6),  # fraction of max speed
        st.floats(0.05, 1.5),
    ),
    min_size=1,
    max_size=6,
)


@settings(max_examples=40, deadline=None)
@given(commands)
def test_hard_stops_are_never_exceeded(sequence):
    p = plant()
    t = 0.0
    for fractions, seconds in sequence:
        p.command(np.asarray(fractions) * V_MAX)  # includes beyond-limit demands
        for _ in range(round(seconds / DT)):
            t += DT
            p.step(t, DT)
            for i, (low, high) in enumerate(LIMITS):
                if math.isfinite(low):
                    assert low <= p.q[i] <= high, f"joint {i + 1} left its limits"
            assert np.all(np.abs(p.v) <= V_MAX + 1e-12)
        measured = p.measured_positions()
        for i, (low, high) in enumerate(LIMITS):
            if math.isfinite(low):
                assert low <= measured[i] <= high
        pressing = np.abs(np.asarray(fractions)) > 0.1
        flagged = p.at_min | p.at_max
        on_stop = (p.q <= p.lower + 1e-12) | (p.q >= p.upper - 1e-12)
        assert np.all(flagged[on_stop & pressing]), "a joint on its stop must be flagged"


def test_resolver_quantises_and_adds_the_configured_noise():
    cfg = EmulatorConfig(resolver=Resolver(bits=16, noise_rad=2e-4))
    p = Plant(ROBOT, cfg, np.random.default_rng(3))
    lsb = 2 * math.pi / (1 << 16)
    samples = np.array([p.measured_positions() for _ in range(4000)])
    steps = samples / lsb
    assert np.allclose(steps, np.round(steps), atol=1e-6)
    # Quantisation adds lsb^2/12 to the variance.
    expected = math.sqrt(2e-4**2 + lsb**2 / 12)
    assert np.allclose(samples.std(axis=0), expected, rtol=0.1)


def test_wrist_roll_is_continuous_and_reported_wrapped():
    p = plant(resolver=Resolver(noise_rad=0.0))
    run(p, [0, 0, 0, 0, 0, V_MAX[5]], 5.0)  # about 5 rad
    assert p.q[5] > math.pi
    reported = p.measured_positions()[5]
    assert -math.pi <= reported < math.pi
    assert math.isclose(math.remainder(reported - p.q[5], 2 * math.pi), 0.0, abs_tol=1e-4)


class VectorPlant:
    """The joints as NumPy integrates them, all six at once per 1 ms step: an
    independent statement of the plant's rules, against which `Plant`'s per-joint
    arithmetic is checked."""

    def __init__(self, p: Plant) -> None:
        self.p, self.q, self.v = p, p.q.copy(), p.v.copy()
        self.demand, self.ramp = np.zeros(6), None

    def command(self, velocities: np.ndarray) -> None:
        self.demand, self.ramp = np.clip(velocities, -self.p.v_max, self.p.v_max), None

    def stop(self, now: float, ramp_s: float) -> None:
        self.demand = np.zeros(6)
        decel = self.p.v_max / ramp_s
        if self.ramp is None or np.any(decel > self.ramp[2]):
            self.ramp = (now, np.abs(self.v), decel)

    def step(self, now: float, dt: float, stuck: np.ndarray) -> None:
        p = self.p
        magnitude = np.maximum(np.abs(self.demand) - p.deadband, 0.0)
        target = np.sign(self.demand) * magnitude * p.v_max / (p.v_max - p.deadband)
        error = target - self.v
        t_sat = np.clip((np.abs(error) - p.a_max * p.tau) / p.a_max, 0.0, dt)
        v1 = self.v + np.sign(error) * p.a_max * t_sat
        q1 = self.q + self.v * t_sat + 0.5 * np.sign(error) * p.a_max * t_sat**2
        decay = np.exp(-(dt - t_sat) / p.tau)
        v = np.clip(target - (target - v1) * decay, -p.v_max, p.v_max)
        q = q1 + target * (dt - t_sat) - (target - v1) * p.tau * (1.0 - decay)
        if self.ramp is not None:
            start, v0, decel = self.ramp
            cap = np.maximum(v0 - decel * max(now - start, 0.0), 0.0)
            cap[cap < 1e-12] = 0.0
            capped = np.abs(v) > cap
            v = np.clip(v, -cap, cap)
            q = np.where(capped, self.q + 0.5 * (self.v + v) * dt, q)
        v, q = np.where(stuck, 0.0, v), np.where(stuck, self.q, q)
        below = ~p.continuous & (q <= p.lower)
        above = ~p.continuous & (q >= p.upper)
        q = np.where(below, p.lower, np.where(above, p.upper, q))
        self.v = np.where((below & (v < 0)) | (above & (v > 0)), 0.0, v)
        self.q = q


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["command", "stop", "stuck"]),
            st.lists(st.floats(-1.5, 1.5), min_size=6, max_size=6),
            st.floats(0.01, 0.8),
        ),
        min_size=1,
        max_size=8,
    )
)
def test_per_joint_integration_equals_the_vectorised_1ms_stepping(events):
    """Commands, stop ramps (steeper and gentler), stuck joints and the hard stops,
    1 ms at a time: the plant's per-joint arithmetic stays on the vectorised reference."""
    p = plant()
    ref = VectorPlant(p)
    t = 0.0
    for kind, values, seconds in events:
        if kind == "command":
            p.command(np.asarray(values) * V_MAX)
            ref.command(np.asarray(values) * V_MAX)
        elif kind == "stop":
            ramp = 0.05 + abs(values[0]) / 3
            p.stop(t, ramp)
            ref.stop(t, ramp)
        else:
            p.stuck = np.asarray(values) > 0.9
        for _ in range(round(seconds / DT)):
            t += DT
            p.step(t, DT)
            ref.step(t, DT, p.stuck)
            assert np.allclose(p.q, ref.q, rtol=0, atol=1e-12)
            assert np.allclose(p.v, ref.v, rtol=0, atol=1e-12)


# -- contact stops ------------------------------------------------------------------------------
def test_a_contact_stop_holds_a_joint_as_a_hard_stop_does_and_lets_it_back_out():
    """Joint 3 driven up against a contact stop 0.05 rad on: it lands on it and loses its
    speed into it, is flagged, stays free the other way, and passes once it is lifted."""
    p = plant()
    free = ([-math.inf] * 6, [math.inf] * 6)
    q0 = float(p.q[2])
    upper = list(free[1])
    upper[2] = q0 + 0.05
    p.set_contact_stops(free[0], upper)
    t = run(p, [0, 0, 0.2, 0, 0, 0], 1.0)
    assert p.q[2] == q0 + 0.05 and p.v[2] == 0.0
    assert p.at_max[2] and not p.at_min[2]
    t = run(p, [0, 0, -0.2, 0, 0, 0], 0.5, t)
    assert p.q[2] < q0 + 0.05 - 0.02 and p.v[2] < 0.0
    assert not p.at_max[2]
    p.set_contact_stops(*free)
    run(p, [0, 0, 0.2, 0, 0, 0], 1.5, t)
    assert p.q[2] > q0 + 0.1


def test_a_contact_stop_set_under_a_moving_joint_takes_its_speed_at_once():
    """The world sets a stop where the joint is when it touches: its speed into the
    stop is gone that instant (a report before the next step shows it at rest), its
    speed away is kept, and other joints run on."""
    p = plant()
    run(p, [0.1, 0, -0.2, 0, 0, 0], 1.0)
    lower, upper = [-math.inf] * 6, [math.inf] * 6
    lower[2] = float(p.q[2])  # joint 3 is moving down onto it
    upper[0] = float(p.q[0]) + 1.0  # joint 1 is moving up, far from it
    speed = float(p.v[0])
    p.set_contact_stops(lower, upper)
    assert p.v[2] == 0.0 and p.v[0] == speed
    q = p.q.copy()
    run(p, [0.1, 0, -0.2, 0, 0, 0], 0.5, 1.0)
    assert p.q[2] == q[2] and p.q[0] > q[0]


@settings(max_examples=30, deadline=None)
@given(commands, st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6))
def test_contact_stops_are_never_passed(sequence, offsets):
    """Random commands against contact stops some way off each joint: never beyond."""
    p = plant()
    stops = (p.q + np.asarray(offsets)).tolist()
    lower = [s if o < 0 else -math.inf for s, o in zip(stops, offsets, strict=True)]
    upper = [s if o >= 0 else math.inf for s, o in zip(stops, offsets, strict=True)]
    p.set_contact_stops(lower, upper)
    t = 0.0
    for fractions, seconds in sequence:
        p.command(np.asarray(fractions) * V_MAX)
        for _ in range(round(seconds / DT)):
            t += DT
            p.step(t, DT)
            assert np.all(p.q >= np.array(lower)) and np.all(p.q <= np.array(upper))
