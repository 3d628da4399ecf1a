"""Safety layer: every command finite, in limits, rate-limited; watchdog, start-up and workspace."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.backends.sim import SimRobot
from robots.config import RobotConfig, SafetyConfig, load_robot_config
from robots.safety import (
    STARTUP_TOLERANCE,
    SafetyLayer,
    SafetyState,
    approach,
    box_distance,
    brake,
    braking_speed,
    clamp_to_limits,
    limit_acceleration,
    limit_step,
    limit_velocity,
    reject_non_finite,
)
from sim.mujoco_arm import MujocoArm
from stlie.errors import ConfigError, SafetyError

DT = 0.005
TOL = 1e-9


def small_config(**safety: object) -> RobotConfig:
    s = dict(max_velocity=[2.0, 3.0, 1.0], max_acceleration=[10.0, 20.0, 5.0], max_step=0.02, startup_speed=0.5)
    s.update(safety)
    return RobotConfig(
        name="test3", type="sim", joint_names=["a", "b", "c"], lower_limits=[-1.0, -2.0, 0.0],
        upper_limits=[1.0, 2.0, 3.0], home=[0.0, 0.0, 1.0], safety=SafetyConfig(**s),
    )


class Checker:
    """Asserts the layer's guarantees on a sequence of commands."""

    def __init__(self, layer: SafetyLayer, start: np.ndarray) -> None:
        self.layer = layer
        self.prev = clamp_to_limits(start, layer.lower, layer.upper)
        self.vel = np.zeros(layer.n)

    def __call__(self, cmd: np.ndarray, accel: bool = True) -> None:
        L = self.layer
        assert cmd.shape == (L.n,) and np.all(np.isfinite(cmd))
        assert np.all(cmd >= L.lower - TOL) and np.all(cmd <= L.upper + TOL)
        step = cmd - self.prev
        assert np.all(np.abs(step) <= L.max_step + TOL)
        vel = step / L.dt
        assert np.all(np.abs(vel) <= L.max_velocity * (1 + 1e-9) + 1e-6)
        if accel:
            assert np.all(np.abs(vel - self.vel) / L.dt <= L.max_acceleration * (1 + 1e-9) + 1e-4)
        self.prev, self.vel = cmd, vel


# ----------------------------------------------------------------------------- pure clamps
def test_pure_clamps() -> None:
    lo, hi = np.array([-1.0, 0.0]), np.array([1.0, 2.0])
    np.testing.assert_array_equal(clamp_to_limits(np.array([5.0, -3.0]), lo, hi), [1.0, 0.0])
    prev = np.zeros(2)
    np.testing.assert_allclose(limit_velocity(np.array([1.0, -1.0]), prev, np.array([2.0, 4.0]), 0.01), [0.02, -0.04])
    np.testing.assert_allclose(limit_step(np.array([1.0, 0.001]), prev, 0.01), [0.01, 0.001])
    v = limit_acceleration(np.array([1.0, 1.0]), prev, np.array([0.0, 1.0]), np.array([10.0, 10.0]), 0.01)
    np.testing.assert_allclose(v, [0.001, 0.011])  # velocity may change by 0.1 rad/s per tick
    np.testing.assert_allclose(brake(np.zeros(2), np.array([1.0, -0.05]), np.array([10.0, 10.0]), 0.01), [0.009, 0.0])
    assert reject_non_finite(np.array([1.0, np.nan]), 2) is None and reject_non_finite(None, 2) is None
    with pytest.raises(SafetyError, match="shape"):
        reject_non_finite(np.zeros(3), 2)
    np.testing.assert_allclose(approach(np.zeros(2), np.array([1.0, 0.5]), 0.5, 0.01), [0.005, 0.0025])
    assert box_distance(np.array([0.5, 0, 0]), np.zeros(3) - 0.1, np.zeros(3) + 0.1) == pytest.approx(0.4)


@given(st.floats(0.0, 2.0), st.floats(0.5, 50.0))
def test_braking_speed_stops_within_distance(distance: float, accel: float) -> None:
    v = float(braking_speed(np.array(distance), np.array(accel), DT))
    x, vel = 0.0, v
    x += vel * DT  # the tick that moves at v
    while vel > 0:
        vel = max(vel - accel * DT, 0.0)
        x += vel * DT
    assert x <= distance + 1e-12
    assert np.isinf(braking_speed(np.array(distance), np.array(np.inf), DT))


def test_limit_acceleration_brakes_before_joint_limit() -> None:
    lo, hi, a = np.array([-1.0]), np.array([1.0]), np.array([10.0])
    q, v = np.array([0.0]), np.array([0.0])
    for _ in range(400):  # push hard at the upper limit, then let go
        new = limit_acceleration(np.array([1.0]), q, v, a, DT, lo, hi)
        assert new[0] <= 1.0 + 1e-12
        assert abs((new[0] - q[0]) / DT - v[0]) <= a[0] * DT + 1e-9
        q, v = new, (new - q) / DT
    assert q[0] == pytest.approx(1.0, abs=1e-3)


# ----------------------------------------------------------------------------- properties
extreme = st.one_of(
    st.floats(-5.0, 5.0), st.sampled_from([1e6, -1e6, np.nan, np.inf, -np.inf]), st.floats(allow_nan=True, allow_infinity=True)
)
target_st = st.one_of(st.none(), st.lists(extreme, min_size=3, max_size=3).map(np.array))
age_st = st.one_of(st.floats(0.0, 0.2), st.floats(0.0, 3.0), st.sampled_from([np.nan, np.inf, 0.26, 1.01]))


@settings(max_examples=150, deadline=None)
@given(
    start=st.lists(st.floats(-3.0, 4.0), min_size=3, max_size=3).map(np.array),
    ticks=st.lists(st.tuples(target_st, age_st, st.integers(1, 40)), min_size=1, max_size=20),
)
def test_every_command_is_safe(start: np.ndarray, ticks: list) -> None:
    layer = SafetyLayer(small_config(), DT)
    check = Checker(layer, start)
    current = start.copy()
    k = 0
    for target, age, repeat in ticks:  # each target held for a while, so joints reach speed and limits
        for _ in range(repeat):
            cmd = layer.step(target, k * DT, age, current)
            check(cmd)
            current = cmd + 0.01  # a robot lagging its commands
            k += 1
    assert layer.state.value in ("startup", "tracking", "holding", "stopped")


@settings(max_examples=20, deadline=None)
@given(
    start=st.lists(st.floats(-0.9, 0.9), min_size=3, max_size=3).map(np.array),
    target=st.lists(st.floats(-1e6, 1e6), min_size=3, max_size=3).map(np.array),
)
def test_startup_from_far_pose_never_jumps(start: np.ndarray, target: np.ndarray) -> None:
    start = start + np.array([0.0, 0.0, 1.5])  # inside the limits of joint c too
    layer = SafetyLayer(small_config(), DT)
    check = Checker(layer, start)
    first = layer.step(target, 0.0, 0.0, start)
    assert np.all(np.abs(first - start) <= layer.max_acceleration * DT * DT + 1e-12)  # starts at rest, where the robot is
    cmd = first
    check(first)
    for k in range(1, 2000):
        if layer.state.value != "startup":
            break
        cmd = layer.step(target, k * DT, 0.0, cmd)
        check(cmd)
        assert np.max(np.abs(check.vel)) <= layer.startup_speed + 1e-6
    assert layer.state.value == "tracking"
    np.testing.assert_allclose(cmd, clamp_to_limits(target, layer.lower, layer.upper), atol=STARTUP_TOLERANCE)  # hand-off to tracking happens within the tolerance


# ----------------------------------------------------------------------------- watchdog
def test_watchdog_hold_stop_and_smooth_reapproach() -> None:
    layer = SafetyLayer(small_config(), DT)
    check = Checker(layer, np.array([0.0, 0.0, 1.0]))
    q = np.array([0.0, 0.0, 1.0])
    t = 0.0
    for k in range(400):  # reach tracking, then follow a moving target
        target = np.array([0.3, 0.5, 1.2]) + 0.3 * np.sin(0.01 * k)  # up to 0.6 rad/s, above startup_speed
        q = layer.step(target, t, 0.0, q)
        check(q)
        if layer.state.value == "startup":
            assert np.max(np.abs(check.vel)) <= 2 * layer.startup_speed + 1e-6
        t += DT
    assert layer.state.value == "tracking" and np.max(np.abs(check.vel)) > 0.05
    age, last_target = 0.0, target
    for _ in range(300):  # data stops: hold (decelerate), then stop
        age += DT
        stale = last_target if age <= layer.hold_after_s else np.array([0.9, -1.9, 2.9])  # garbage must be ignored
        q = layer.step(stale, t, age, q)
        check(q)
        t += DT
        if age > layer.hold_after_s:
            assert layer.state.value in ("holding", "stopped")
        if age > layer.hold_after_s + 0.2:  # 0.6 rad/s braked at >= 5 rad/s^2 takes 0.12 s
            assert np.max(np.abs(check.vel)) < 1e-9
    assert layer.state.value == "stopped"
    rest = q.copy()
    robot_pose = rest + np.array([0.004, -0.004, 0.0])  # the robot settled a little off its last command
    for _ in range(100):
        q = layer.step(np.array([0.9, -1.9, 2.9]), t, 5.0, robot_pose)
        check(q)
        t += DT
    np.testing.assert_allclose(q, robot_pose, atol=1e-9)  # stopped: the command is the robot's pose
    far = np.array([0.9, -1.9, 2.9])
    q = layer.step(far, t, 0.0, robot_pose)  # fresh data again
    check(q)
    assert layer.state.value == "startup"
    while layer.state.value == "startup":
        t += DT
        q = layer.step(far, t, 0.0, q)
        check(q)
        assert np.max(np.abs(check.vel)) <= layer.startup_speed + 1e-6
    assert layer.state.value == "tracking"
    states = [e[2] for e in layer.events]
    assert states == ["tracking", "holding", "stopped", "startup", "tracking"]
    assert layer.counters["holding"] > 0 and layer.counters["stopped"] > 0 and layer.counters["startup"] > 0


def test_counters_record_each_clamp() -> None:
    layer = SafetyLayer(small_config(startup_speed=100.0), DT)
    q = np.array([0.0, 0.0, 1.0])
    q = layer.step(np.array([0.0, 0.0, 1.0]), 0.0, 0.0, q)  # already there: straight to tracking
    assert layer.state.value == "tracking"
    layer.step(np.array([np.nan, 0.0, 1.0]), DT, 0.0, q)
    layer.step(None, 2 * DT, 0.0, q)
    for k in range(3, 30):
        layer.step(np.array([50.0, 0.0, 1.0]), k * DT, 0.0, q)
    c = layer.counters
    assert c["non_finite"] == 1 and c["no_target"] == 1
    assert c["joint_limit"] == 27 and c["acceleration"] > 0 and c["velocity"] > 0
    assert c["workspace"] == 0 and c["stopped"] == 0


def test_bad_configs_and_inputs() -> None:
    with pytest.raises(ConfigError, match="hold_after_s"):
        SafetyLayer(small_config(hold_after_s=2.0, stop_after_s=1.0), DT)
    with pytest.raises(ConfigError, match="dt"):
        SafetyLayer(small_config(), 0.0)
    layer = SafetyLayer(small_config(), DT)
    with pytest.raises(SafetyError, match="non-finite"):
        layer.step(np.zeros(3), 0.0, 0.0, np.array([np.nan, 0.0, 1.0]))
    with pytest.raises(SafetyError, match="shape"):
        layer.step(np.zeros(3), 0.0, 0.0, np.zeros(2))


# ----------------------------------------------------------------------------- workspace + robot
def test_workspace_box_is_never_left() -> None:
    cfg = load_robot_config("sim")
    arm = MujocoArm("ur5e")
    lo, hi = np.array(cfg.retarget.workspace_min), np.array(cfg.retarget.workspace_max)
    layer = SafetyLayer(cfg, DT, ee_position=arm.fk, workspace_margin=0.0)
    home = np.array(cfg.home)
    check = Checker(layer, home)
    q = home
    for k in range(600):  # sweep the shoulder lift far down: the flange would dive through the floor of the box
        target = home + np.array([0.0, 1.2, 0.0, 0.0, 0.0, 0.0]) * min(1.0, k / 200)
        q = layer.step(target, k * DT, 0.0, q)
        check(q, accel=False)  # stopping dead at the edge is the one allowed abrupt stop
        assert box_distance(arm.fk(q), lo, hi) <= 1e-9
    assert layer.counters["workspace"] > 0
    assert arm.fk(q)[2] < lo[2] + 0.02  # it did go as far as the box allows


def test_a_target_inside_the_box_is_reached_along_its_face() -> None:
    """Found in a sweep (basketball_signal_5, 100 ms): the flange at the box's top face, the target inside the box
    below it. The rate-limited step toward it (each joint its own bounded move, so not along the straight line)
    pointed up through the face; it was refused, the arm stopped there and every later tick's step was refused
    again: held for good, in start-up here, for 2 s in tracking in the sweep. The step's push through the face is
    taken out instead: the arm slides along the face, never leaves the box, keeps its rate limits, and arrives."""
    cfg = load_robot_config("sim")
    arm = MujocoArm("ur5e")
    layer = SafetyLayer(cfg, DT, ee_position=arm.fk)
    lo, hi = layer.workspace_min, layer.workspace_max
    start = np.array([2.89, -1.98, 1.74, -2.144, -1.5, -0.3])
    target = np.array([2.9, -1.32, 1.32, -2.16, -1.5, -0.3])
    assert hi[2] - 1e-3 < arm.fk(start)[2] <= hi[2] and box_distance(arm.fk(target), lo, hi) == 0.0
    check = Checker(layer, start)
    q = start
    for k in range(400):  # 2 s
        q = layer.step(target, k * DT, 0.0, q)
        check(q)  # acceleration included: no stop dead
        assert box_distance(arm.fk(q), lo, hi) <= 1e-9
    assert layer.state == SafetyState.TRACKING and layer.counters["workspace"] > 0
    assert np.abs(q - target).max() < 1e-3, q - target


def test_sim_robot_never_refuses_safety_output() -> None:
    cfg = load_robot_config("sim")
    rng = np.random.default_rng(4)
    start = np.array(cfg.home) + rng.uniform(-0.5, 0.5, 6)
    layer = SafetyLayer(cfg, 1.0 / cfg.control_rate_hz)
    with SimRobot(cfg, realtime=False, initial_pose=start) as robot:
        for k in range(300):
            target = rng.choice([np.nan, 1e6, -1e6, 0.5]) * np.ones(6) if k % 7 == 0 else np.array(cfg.home) + rng.normal(0, 2, 6)
            cmd = layer.step(target, k * 0.005, 0.0, robot.read_state().position)
            robot.command_positions(cmd)  # SimRobot raises SafetyError on anything out of limits
    # ...and a deliberately unsafe command is refused, so the check above could fail.
    with SimRobot(cfg, realtime=False) as robot, pytest.raises(SafetyError):
        robot.command_positions(np.array(cfg.upper_limits) + 0.01)


def test_config_without_rate_limits_still_bounds_steps() -> None:
    cfg = dataclasses.replace(small_config(), safety=SafetyConfig(max_step=0.01))
    layer = SafetyLayer(cfg, DT)
    np.testing.assert_allclose(layer.max_velocity, 0.01 / DT)
    check = Checker(layer, np.zeros(3) + 1.0)
    q = np.ones(3)
    for k in range(50):
        q = layer.step(np.array([-1.0, 2.0, 0.0]), k * DT, 0.0, q)
        check(q)


def test_startup_hands_off_to_a_target_moving_faster_than_startup_speed() -> None:
    """A fast operator (a swing above startup_speed that never pauses) is still caught, and the
    hand-off from start-up to tracking never breaks the velocity or acceleration limits."""
    from robots.safety import STARTUP_HANDOFF_GAP

    layer = SafetyLayer(small_config(), DT)
    q = np.array([0.0, 0.0, 1.0])
    check = Checker(layer, q)
    centre = np.array([0.4, 0.6, 1.3])
    for k in range(int(6.0 / DT)):
        t = k * DT
        target = centre + 0.4 * np.sin(2.0 * t)  # peak 0.8 rad/s, above startup_speed 0.5, never at rest
        q = layer.step(target, t, 0.0, q)
        check(q)
        if layer.state.value == "tracking":
            break
    assert layer.state.value == "tracking", "start-up never converged on a moving target"
    assert np.max(np.abs(q - target)) <= STARTUP_HANDOFF_GAP + 1e-9
    for k2 in range(k + 1, k + 400):  # and it then follows within the limits
        target = centre + 0.4 * np.sin(2.0 * k2 * DT)
        q = layer.step(target, k2 * DT, 0.0, q)
        check(q)
    assert np.max(np.abs(q - target)) < 0.05


@settings(max_examples=200, deadline=None)
@given(st.floats(0.1, 10.0), st.floats(0.5, 50.0), st.floats(1e-3, 0.02), st.floats(0.0, 5.0))
def test_farther_than_the_braking_distance_the_limit_cap_cannot_bind(vmax, amax, dt, extra):
    """The layer skips the braking cap far from every limit; there it must change nothing."""
    from robots.safety import braking_distance, braking_speed, limit_acceleration

    v_next = vmax + amax * dt  # the fastest the acceleration clamp can allow next tick
    far = float(braking_distance(np.array(v_next), np.array(amax), dt)) * 1.01 + 1e-9
    d = far + extra
    assert float(braking_speed(np.array(d), np.array(amax), dt)) >= v_next
    prev = np.zeros(1)
    for v_prev in (-vmax, 0.0, vmax):
        for q in (prev - 2 * vmax * dt, prev + 2 * vmax * dt):
            free = limit_acceleration(q, prev, np.array([v_prev]), np.array([amax]), dt)
            capped = limit_acceleration(q, prev, np.array([v_prev]), np.array([amax]), dt, prev - d, prev + d)
            assert np.array_equal(free, capped)


# ----------------------------------------------------------------------------- several arms at once
def _arm_stream(rng: np.random.Generator, cfg: RobotConfig, ticks: int) -> list:
    """(target or None, data age) per tick: smooth motion with bursts of noise, jumps, NaN, gaps, stale and dead data."""
    n = len(cfg.joint_names)
    home = np.array(cfg.home)
    x, mode, out = home.copy(), 0, []
    for k in range(ticks):
        if rng.random() < 0.004:
            mode = int(rng.choice([0, 0, 1, 2, 3, 4]))
        x = home + 0.8 * np.sin(0.01 * k * np.arange(1, n + 1)) if mode == 2 else x + rng.normal(0, 0.02 if mode == 1 else 0.001, n)
        target, r = x.copy(), rng.random()
        if r < 0.02:
            target = None
        elif r < 0.03:
            target[rng.integers(n)] = np.nan
        elif r < 0.04:
            target = target + rng.normal(0, 2, n)  # a jump, often beyond the limits
        age = {3: 0.3 + 0.2 * rng.random(), 4: 5.0}.get(mode, 0.01)
        out.append((target, age))
    return out


@pytest.mark.parametrize("robot,arms", [("ur5e", 3), ("sim", 4)])
def test_a_layer_for_several_arms_gives_each_arm_what_its_own_layer_would(robot: str, arms: int) -> None:
    """The session steps one layer for all its arms; every arm's commands, state, counters and events
    must be exactly those of a layer of its own, through start-up, tracking, holding, stops, bad targets and the box."""
    cfg = load_robot_config(robot)
    dt = 1.0 / cfg.control_rate_hz
    fk = MujocoArm("ur5e").fk
    ticks = 2500
    streams = [_arm_stream(np.random.default_rng(10 * arms + b), cfg, ticks) for b in range(arms)]
    shared = SafetyLayer(cfg, dt, ee_position=fk, arms=arms)
    own = [SafetyLayer(cfg, dt, ee_position=fk) for _ in range(arms)]
    rng = np.random.default_rng(arms)
    q_shared = np.clip(np.array(cfg.home) + rng.normal(0, 0.2, (arms, len(cfg.home))), cfg.lower_limits, cfg.upper_limits)
    q_own = q_shared.copy()
    seen: set[str] = set()
    for k in range(ticks):
        cmds = shared.step_arms([s[k][0] for s in streams], k * dt, [s[k][1] for s in streams], q_shared)
        for b in range(arms):
            q_own[b] = own[b].step(streams[b][k][0], k * dt, streams[b][k][1], q_own[b])
            assert shared.state_of(b) == own[b].state, (k, b)
            seen.add(own[b].state.value)
        np.testing.assert_array_equal(cmds, q_own, err_msg=f"tick {k}")
        q_shared = cmds
    for b in range(arms):
        assert shared.counters_of(b) == own[b].counters
        assert list(shared.arm(b).events) == list(own[b].events)
    assert seen == {"startup", "tracking", "holding", "stopped"}, seen  # every state was exercised
    fired = {key for layer in own for key, v in layer.counters.items() if v}
    assert {"non_finite", "no_target", "joint_limit", "velocity", "acceleration", "workspace"} <= fired, fired


def test_a_layer_for_several_arms_refuses_one_arm_calls_and_bad_shapes() -> None:
    cfg = small_config()
    layer = SafetyLayer(cfg, DT, arms=2)
    with pytest.raises(SafetyError, match="step_arms"):
        layer.step(np.zeros(3), 0.0, 0.0, np.zeros(3))
    with pytest.raises(SafetyError, match="1 targets for 2 arms"):
        layer.step_arms([np.zeros(3)], 0.0, 0.0, np.zeros((2, 3)))
    with pytest.raises(SafetyError, match=r"shape \(2, 3\)"):
        layer.step_arms([np.zeros(3)] * 2, 0.0, 0.0, np.zeros(3))
    with pytest.raises(SafetyError, match=r"target must have shape \(3,\)"):
        layer.step_arms([np.zeros(3), np.zeros(4)], 0.0, 0.0, np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="at least 1"):
        SafetyLayer(cfg, DT, arms=0)


# ----------------------------------------------------------------------------- the box check's FK skip
@pytest.mark.parametrize("robot", ["ur5e", "sim_so101"])
def test_reach_bounds_bound_every_end_effector_move(robot: str) -> None:
    """|fk(q1) - fk(q2)| <= sum(bound * |q1 - q2|) for any pair, and the bound is not vacuous."""
    from robots.description import load_model, reach_bounds

    cfg = load_robot_config(robot)
    arm = MujocoArm(cfg.model, ee_site=cfg.retarget.ee_site)
    reach = reach_bounds(load_model(cfg.model), cfg.joint_names, cfg.retarget.ee_site)
    assert reach is not None and reach.shape == (len(cfg.joint_names),)
    lo, hi = np.array(cfg.lower_limits), np.array(cfg.upper_limits)
    rng = np.random.default_rng(3)
    tightest = 0.0
    for k in range(3000):
        q1 = rng.uniform(lo, hi)
        dq = rng.normal(0, 1.0 if k % 2 else 0.01, len(lo)) * (rng.random(len(lo)) < 0.5)  # some joints at a time
        q2 = np.clip(q1 + dq, lo, hi)
        moved = np.linalg.norm(arm.fk(q1) - arm.fk(q2))
        bound = np.abs(q1 - q2) @ reach
        assert moved <= bound * (1 + 1e-9) + 1e-12, (q1, q2)
        if bound > 1e-6:
            tightest = max(tightest, moved / bound)
    assert tightest > 0.5  # a loose bound would only cost speed, but a wrong one (too small) fails above


def test_reach_bounds_refuse_a_joint_they_do_not_know() -> None:
    from robots.description import load_model, reach_bounds

    cfg = load_robot_config("ur5e")
    assert reach_bounds(load_model(cfg.model), cfg.joint_names[1:], cfg.retarget.ee_site) is None  # the base pan is missing


@pytest.mark.parametrize("robot", ["ur5e", "sim"])
def test_the_box_check_with_a_reach_bound_decides_as_without_it(robot: str) -> None:
    """ee_reach only skips forward kinematics the bound makes unnecessary: every command, counter and event equal."""
    from robots.description import load_model, reach_bounds

    cfg = load_robot_config(robot)
    dt = 1.0 / cfg.control_rate_hz
    arm = MujocoArm(cfg.model, ee_site=cfg.retarget.ee_site)
    calls = {"plain": 0, "bounded": 0}

    def counted(which):
        def fk(q):
            calls[which] += 1
            return arm.fk(q)
        return fk

    arms, ticks = 3, 3000
    reach = reach_bounds(load_model(cfg.model), cfg.joint_names, cfg.retarget.ee_site)
    plain = SafetyLayer(cfg, dt, ee_position=counted("plain"), arms=arms)
    bounded = SafetyLayer(cfg, dt, ee_position=counted("bounded"), arms=arms, ee_reach=reach)
    sliding = {"plain": 0, "bounded": 0}  # FK calls of the slide along a face: the same work for both

    def count_slides(layer, which):
        inner = layer._slide

        def slide(k, cmd):
            before = calls[which]
            out = inner(k, cmd)
            sliding[which] += calls[which] - before
            return out
        layer._slide = slide

    count_slides(plain, "plain")
    count_slides(bounded, "bounded")
    streams = [_arm_stream(np.random.default_rng(40 + b), cfg, ticks) for b in range(arms)]
    home = np.array(cfg.home)
    dive = home + np.array([0.0, 1.2, 0.0, 0.0, 0.0, 0.0])  # arm 0 dives through the box's floor now and then
    q_a = np.tile(home, (arms, 1))
    q_b = q_a.copy()
    for k in range(ticks):
        targets = [s[k][0] for s in streams]
        if (k // 400) % 2:
            targets[0] = dive
        ages = [s[k][1] for s in streams]
        q_a = plain.step_arms(targets, k * dt, ages, q_a)
        q_b = bounded.step_arms(targets, k * dt, ages, q_b)
        np.testing.assert_array_equal(q_a, q_b, err_msg=f"tick {k}")
    for b in range(arms):
        assert plain.counters_of(b) == bounded.counters_of(b)
        assert list(plain.arm(b).events) == list(bounded.arm(b).events)
    assert plain.counters_of(0)["workspace"] > 0  # the box acted
    assert sliding["plain"] == sliding["bounded"] > 0
    assert calls["bounded"] - sliding["bounded"] < 0.5 * (calls["plain"] - sliding["plain"]), calls  # and most ticks needed no FK
    with pytest.raises(ConfigError, match="ee_reach"):
        SafetyLayer(cfg, dt, ee_reach=[1.0, 2.0])
