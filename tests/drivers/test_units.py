"""Units and signs of servo registers: round trips, known values, clamping."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from forbal_core.drivers import units
from forbal_core.errors import LimitError, RobotConfigError
from forbal_core.robot import Robot, Servo, load_robot

from ._dynamixel_support import with_random_servos

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def robot5() -> Robot:
    return load_robot("forbal5")


def _servo(robot: Robot, joint: str, **update: Any) -> Servo:
    return robot.servo(joint).model_copy(update=update)


@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("gear", [1.0, 2.5])
def test_ticks_round_trip_within_half_tick(robot5: Robot, direction: int, gear: float) -> None:
    servo = _servo(robot5, "q11", direction=direction, gear=gear, zero_offset_rad=0.1)
    lo, hi = units.ticks_range_rad(servo)
    q = RNG.uniform(lo + 0.01, hi - 0.01, size=1000)
    ticks = units.rad_to_ticks(servo, q)
    assert ticks.dtype == np.int64
    back = units.ticks_to_rad(servo, ticks)
    assert np.all(np.abs(back - q) <= 0.5 * units.RAD_PER_TICK / gear + 1e-12)
    # ticks -> rad -> ticks is exact
    t = RNG.integers(0, 4096, size=500)
    assert np.array_equal(units.rad_to_ticks(servo, units.ticks_to_rad(servo, t)), t)


def test_ticks_known_values(robot5: Robot) -> None:
    servo = _servo(robot5, "q11")
    assert units.rad_to_ticks(servo, 0.0) == 2048
    assert units.rad_to_ticks(servo, np.pi / 2) == 3072
    assert units.rad_to_ticks(_servo(robot5, "q11", direction=-1), np.pi / 2) == 1024
    assert units.ticks_to_rad(servo, 0) == pytest.approx(-np.pi)


def test_ticks_out_of_range_raises_or_clips(robot5: Robot) -> None:
    servo = _servo(robot5, "q11")
    with pytest.raises(LimitError) as info:
        units.rad_to_ticks(servo, [0.0, 3.2])
    assert info.value.value == pytest.approx(3.2)
    assert units.rad_to_ticks(servo, [3.2, -3.2], clip=True).tolist() == [4095, 0]


def test_signed_round_trip() -> None:
    for size in (1, 2, 4):
        bits = 8 * size
        v = RNG.integers(-(1 << (bits - 1)), 1 << (bits - 1), size=1000)
        raw = units.to_unsigned(v, size)
        assert np.all((raw >= 0) & (raw < (1 << bits)))
        assert np.array_equal(units.to_signed(raw, size), v)
    assert units.to_signed(0xFFFF, 2) == -1
    assert units.to_signed(0xFFFFFFFF, 4) == -1
    with pytest.raises(LimitError):
        units.to_unsigned(40000, 2)


def test_velocity_scale_and_sign(robot5: Robot) -> None:
    servo = _servo(robot5, "q21", direction=-1)
    assert units.velocity_raw_to_rad_s(servo, 1) == pytest.approx(-0.229 * 2 * np.pi / 60)
    raw = RNG.integers(-1000, 1000, size=200)
    assert np.array_equal(
        units.rad_s_to_velocity_raw(servo, units.velocity_raw_to_rad_s(servo, raw)), raw
    )


def test_load_round_trip_and_saturation(robot5: Robot) -> None:
    servo, motor = units.servo_and_motor(robot5, "q11")
    assert units.load_raw_to_N_m(servo, motor, 1000) == pytest.approx(motor.stall_torque_N_m)
    raw = RNG.integers(-1000, 1001, size=300)
    tau = units.torque_raw_to_N_m(servo, motor, raw)
    assert np.array_equal(units.N_m_to_torque_raw(servo, motor, tau), raw)
    assert units.N_m_to_load_raw(servo, motor, 10.0) == 1000
    assert units.N_m_to_load_raw(servo, motor, -10.0) == -1000


def test_current_model_deadband_and_inverse(robot5: Robot) -> None:
    servo, motor = units.servo_and_motor(robot5, "q0")
    assert motor.torque_sensing == "current"
    k, b = motor.torque_per_amp_N_m_A, motor.torque_offset_N_m
    # inside the deadband |I| < -b/k the torque is zero
    dead = int(-b / k / motor.current_unit_A) - 1
    assert units.current_raw_to_N_m(servo, motor, [dead, -dead]).tolist() == [0.0, 0.0]
    # 1 A -> k + b
    raw_1A = 1.0 / motor.current_unit_A
    assert units.current_raw_to_N_m(servo, motor, raw_1A) == pytest.approx(k + b)
    assert units.current_raw_to_N_m(servo, motor, -raw_1A) == pytest.approx(-(k + b))
    # torque -> current -> torque within one current quantum of slope k
    tau = RNG.uniform(-3.0, 3.0, size=300)
    back = units.torque_raw_to_N_m(servo, motor, units.N_m_to_torque_raw(servo, motor, tau))
    assert np.all(np.abs(back - tau) <= 0.5 * k * motor.current_unit_A + 1e-12)
    assert units.N_m_to_current_raw(servo, motor, 0.0) == 0


def test_current_needs_constant(robot5: Robot) -> None:
    servo, motor = units.servo_and_motor(robot5, "q11")
    with pytest.raises(RobotConfigError):
        units.current_raw_to_N_m(servo, motor, 100)


def test_gains_scale_and_clamp(robot5: Robot) -> None:
    kp, ki, kd = units.gains_to_si(128, 65536, 16)
    assert (float(kp), float(ki), float(kd)) == (1.0, 1.0, 1.0)
    # The authors' code sets Forbal-2 q21's D above the register (forbal2.ros2_control.xacro)
    s = load_robot("forbal2").servo("q21")
    assert s.position_d_gain > units.GAIN_MAX and s.position_p_gain <= units.GAIN_MAX
    g = units.clamp_gains(s.position_p_gain, s.position_i_gain, s.position_d_gain, where="q21")
    assert (g.p, g.i, g.d) == (s.position_p_gain, s.position_i_gain, units.GAIN_MAX)
    assert len(g.clamped) == 1
    assert f"D gain {s.position_d_gain} clamped to {units.GAIN_MAX}" in g.clamped[0]
    # ... and Forbal-5 q21's within it: kept as they are, nothing reported
    s5 = robot5.servo("q21")
    g5 = units.clamp_gains(s5.position_p_gain, s5.position_i_gain, s5.position_d_gain)
    assert (g5.p, g5.i, g5.d) == (s5.position_p_gain, s5.position_i_gain, s5.position_d_gain)
    assert g5.clamped == ()
    assert units.clamp_gains(100, -5, 50).i == 0
    assert units.clamp_gains(100, 0, 50).clamped == ()


def test_pwm_voltage_temperature() -> None:
    assert units.duty_to_pwm_raw([1.0, -2.0, 0.5]).tolist() == [885, -885, 442]
    assert units.pwm_raw_to_duty(885) == 1.0
    assert units.V_to_voltage_raw(12.0) == 120
    assert units.voltage_raw_to_V(120) == pytest.approx(12.0)
    assert units.C_to_temperature_raw(35.2) == 35
    assert units.temperature_raw_to_C(35) == 35.0


# ------------------------------------------------------------------------------ servo groups
@pytest.mark.parametrize("name", ["forbal2", "forbal5"])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_servo_group_equals_the_per_servo_calls(name: str, seed: int) -> None:
    """One call with a ServoGroup gives bit for bit what one call per servo gives."""
    rng = np.random.default_rng(seed)
    robot = with_random_servos(load_robot(name), rng)
    servos = [robot.servo(j) for j in robot.joint_names]
    motors = [robot.motors[s.model] for s in servos]
    group = units.ServoGroup.of(robot)
    n, rows = len(servos), 100

    def loop(f: Any, values: np.ndarray) -> np.ndarray:  # as the driver did: numpy scalars
        return np.array([[f(k, v) for k, v in enumerate(row)] for row in values])

    ticks = rng.integers(0, 4096, size=(rows, n))
    q = loop(lambda k, t: units.ticks_to_rad(servos[k], t), ticks)
    assert np.array_equal(units.ticks_to_rad(group, ticks), q)
    assert all(
        np.array_equal(units.ticks_to_rad(group, t), qi) for t, qi in zip(ticks, q, strict=True)
    )
    # angles between ticks, some outside the one-turn range (clipped)
    q_any = q + rng.uniform(-0.5, 0.5, size=q.shape) * units.RAD_PER_TICK * 3
    got = units.rad_to_ticks(group, q_any, clip=True)
    assert got.dtype == np.int64
    assert np.array_equal(
        got, loop(lambda k, x: units.rad_to_ticks(servos[k], x, clip=True), q_any)
    )
    assert np.array_equal(units.rad_to_ticks(group, q), ticks)
    vel = rng.integers(-1200, 1200, size=(rows, n))
    assert np.array_equal(
        units.velocity_raw_to_rad_s(group, vel),
        loop(lambda k, r: units.velocity_raw_to_rad_s(servos[k], r), vel),
    )
    raw = rng.integers(-1200, 1200, size=(rows, n))
    expected = loop(lambda k, r: units.torque_raw_to_N_m(servos[k], motors[k], r), raw)
    assert np.array_equal(group.torque_raw_to_N_m(raw), expected)
    assert all(
        np.array_equal(group.torque_raw_to_N_m(r), e) for r, e in zip(raw, expected, strict=True)
    )


def test_servo_group_of_one_current_sensing_model(robot5: Robot) -> None:
    xm = robot5.servo("q0")
    servos = [xm, xm.model_copy(update={"direction": -1, "gear": 2.0})]
    group = units.ServoGroup(servos, robot5.motors)
    raw = RNG.integers(-1200, 1200, size=(50, 2))
    motor = robot5.motors[xm.model]
    expected = np.array(
        [
            [units.torque_raw_to_N_m(s, motor, r) for s, r in zip(servos, row, strict=True)]
            for row in raw
        ]
    )
    assert np.array_equal(group.torque_raw_to_N_m(raw), expected)


def test_servo_group_errors_name_the_joint(robot5: Robot) -> None:
    group = units.ServoGroup.of(robot5)
    k = robot5.joint_names.index("q21")
    q = np.zeros(robot5.n_joints)
    q[k] = 3.3  # beyond the one-turn range
    with pytest.raises(LimitError) as info:
        units.rad_to_ticks(group, q)
    assert info.value.where == "q21" and info.value.value == pytest.approx(3.3)
    # a current-sensing motor without a torque constant: the group raises as the servo would
    xm = robot5.servos[0].model
    motors = dict(robot5.motors)
    motors[xm] = motors[xm].model_copy(update={"torque_per_amp_N_m_A": 0.0})
    with pytest.raises(RobotConfigError):
        units.ServoGroup(robot5.servos, motors).torque_raw_to_N_m(np.zeros(len(robot5.servos)))


@pytest.mark.parametrize("seed", [4, 5])
def test_per_servo_functions_keep_their_formulas(seed: int) -> None:
    """The formulas as they were written before the group kernels (bit for bit)."""
    rng = np.random.default_rng(seed)
    robot = with_random_servos(load_robot("forbal5"), rng)
    for servo in robot.servos:
        motor = robot.motors[servo.model]
        raw = rng.integers(-1200, 1200, size=200)
        if motor.torque_sensing == "current":
            current = raw.astype(float) * motor.current_unit_A
            k, b = motor.torque_per_amp_N_m_A, motor.torque_offset_N_m
            tau_motor = np.sign(current) * np.maximum(0.0, k * np.abs(current) + b)
            expected = servo.direction * servo.gear * tau_motor
        else:
            load = raw.astype(float) * units.LOAD_UNIT
            expected = servo.direction * servo.gear * load * motor.stall_torque_N_m
        assert np.array_equal(units.torque_raw_to_N_m(servo, motor, raw), expected)
        assert all(
            units.torque_raw_to_N_m(servo, motor, r) == e
            for r, e in zip(raw, expected, strict=True)
        )
        q = rng.uniform(-4.0, 4.0, size=200)
        t = units.CENTER_TICK + servo.direction * servo.gear * (q - servo.zero_offset_rad) / (
            units.RAD_PER_TICK
        )
        clipped = np.clip(np.rint(t).astype(np.int64), units.TICK_MIN, units.TICK_MAX)
        assert np.array_equal(units.rad_to_ticks(servo, q, clip=True), clipped)
