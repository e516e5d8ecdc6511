"""Servo units and signs: the ONE place where register values become SI and back.

Everything that crosses the bus is converted here, so the Dynamixel driver, the simulator and the
bus emulator cannot disagree on a sign or a scale. All functions are vectorised over numpy
arrays (scalars work too) and take the joint's :class:`~forbal_core.robot.Servo` (direction,
zero offset, external gear) and, for torque, its :class:`~forbal_core.robot.MotorModel`.

A :class:`ServoGroup` holds the servos of several joints as ``(n,)`` arrays and stands in for a
``Servo`` in the position, velocity and torque conversions, so a driver converts all its joints
in one call (one call per joint costs microseconds of numpy overhead on 0-d arrays); the
formulas are the same code, so a group gives exactly the values of the per-servo calls.

Conventions (X series, Protocol 2.0, ROBOTIS e-Manual):

* Position: 4096 ticks per motor-output revolution, 2048 = centre, position mode 0..4095.
  ``ticks = 2048 + direction * gear * (q - zero_offset) * 4096 / (2 pi)``, rounded;
  ``q = direction * (ticks - 2048) * 2 pi / 4096 / gear + zero_offset``.
* Velocity: 0.229 rpm per unit (= 0.023981 rad/s), signed 32-bit; joint rate is
  ``direction * raw * unit / gear``.
* Present Load (XC430, 2XL430): 0.1 % of the stall torque per unit, signed 16-bit, +-1000.
* Present Current (XM430): ``current_unit_A`` per unit (2.69 mA), signed 16-bit; torque from
  current through the motor's fit ``tau = sign(I) * max(0, k |I| + b)`` (k = torque_per_amp,
  b = torque_offset < 0 gives a deadband of |I| < -b / k).
* Motor torque is at the servo's output shaft; the joint torque is ``direction * gear * tau``.
* Position gains: ``K_PP = P / 128``, ``K_PI = I / 65536``, ``K_PD = D / 16``; each register is
  0..16383 (the authors' Forbal-2 q21 has D = 18000: :func:`clamp_gains` clamps and reports).
* PWM: 885 = 100 % duty. Input voltage 0.1 V per unit, temperature 1 C per unit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from forbal_core.errors import LimitError, RobotConfigError
from forbal_core.robot import MotorModel, Robot, Servo

#: Ticks per revolution of the servo output shaft.
TICKS_PER_REV = 4096
#: The tick of the centre position (q = zero_offset).
CENTER_TICK = 2048
#: Position-mode range of Goal/Present Position.
TICK_MIN, TICK_MAX = 0, 4095
#: Radians per tick at the servo output (0.088 deg).
RAD_PER_TICK = 2.0 * np.pi / TICKS_PER_REV
#: Velocity unit: 0.229 rpm.
VELOCITY_UNIT_RPM = 0.229
VELOCITY_UNIT_RAD_S = VELOCITY_UNIT_RPM * 2.0 * np.pi / 60.0
#: Present Load unit: 0.1 % of the stall torque.
LOAD_UNIT = 0.001
LOAD_MAX = 1000
#: PWM register value of 100 % duty.
PWM_FULL = 885
#: Voltage and temperature units.
VOLTAGE_UNIT_V = 0.1
TEMPERATURE_UNIT_C = 1.0
#: Position gain register scales: K = register / scale.
P_GAIN_SCALE = 128.0
I_GAIN_SCALE = 65536.0
D_GAIN_SCALE = 16.0
#: Register range of Position P/I/D gains (X series).
GAIN_MIN, GAIN_MAX = 0, 16383

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]
#: A conversion constant: one servo's (a float) or one per joint (an array, see ServoGroup).
Factor = float | FloatArray


# ------------------------------------------------------------------------------- raw integers
def to_signed(raw: ArrayLike, size: int) -> IntArray:
    """Interpret unsigned register values of ``size`` bytes (1, 2, 4) as two's complement."""
    bits = 8 * _check_size(size)
    r = np.asarray(raw, dtype=np.int64) & ((1 << bits) - 1)
    return np.where(r >= (1 << (bits - 1)), r - (1 << bits), r)


def to_unsigned(value: ArrayLike, size: int) -> IntArray:
    """Two's-complement encoding of signed ``value`` in ``size`` bytes (what goes on the wire).

    Raises:
        LimitError: A value does not fit a signed ``size``-byte integer.
    """
    bits = 8 * _check_size(size)
    v = np.asarray(value, dtype=np.int64)
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    outside = (v < lo) | (v > hi)
    if outside.any():  # the method: np.any() adds microseconds of dispatch per call
        bad = v[outside].ravel()[0]
        raise LimitError(
            f"{int(bad)} does not fit a signed {size}-byte register [{lo}, {hi}]",
            value=int(bad),
            allowed=(lo, hi),
        )
    return v & ((1 << bits) - 1)


def _check_size(size: int) -> int:
    if size not in (1, 2, 4):
        raise LimitError(f"register size {size} bytes: must be 1, 2 or 4", value=size)
    return size


# ------------------------------------------------------------------------------ servo groups
class ServoGroup:
    """The servos of several joints as arrays, usable wherever a conversion takes a ``Servo``.

    ``direction``, ``gear`` and ``zero_offset_rad`` are ``(n,)`` float arrays in the order of
    ``servos``; values passed with a group broadcast over their last axis (one entry per joint).
    Torque depends on each servo's motor model: :meth:`torque_raw_to_N_m` converts every joint
    by its own motor; the module's torque functions take a group only if all its servos share
    the motor passed.

    Args:
        servos: The servos, in the order of the values to convert (usually joint order).
        motors: Motor data by model name (``robot.motors``); every servo's model must be in it.

    Attributes:
        servos: The servos.
        direction, gear, zero_offset_rad: ``(n,)`` arrays of the servos' constants.
    """

    def __init__(self, servos: Sequence[Servo], motors: Mapping[str, MotorModel]) -> None:
        self.servos = tuple(servos)
        self.direction: FloatArray = np.array([s.direction for s in self.servos], dtype=float)
        self.gear: FloatArray = np.array([s.gear for s in self.servos], dtype=float)
        self.zero_offset_rad: FloatArray = np.array(
            [s.zero_offset_rad for s in self.servos], dtype=float
        )
        # Per-joint motor constants for the torque kernels, so that a robot with load- and
        # current-sensing servos still converts in one pass (np.where picks each joint's kind).
        m = [motors[s.model] for s in self.servos]
        self._scale = self.direction * self.gear
        self._is_current = np.array([x.torque_sensing == "current" for x in m], dtype=bool)
        self._any_current = bool(self._is_current.any())
        self._all_current = bool(self._is_current.all())
        self._stall = np.array([x.stall_torque_N_m for x in m], dtype=float)
        self._current_unit = np.array([x.current_unit_A for x in m], dtype=float)
        self._per_amp = np.array([x.torque_per_amp_N_m_A for x in m], dtype=float)
        self._offset = np.array([x.torque_offset_N_m for x in m], dtype=float)
        #: A current-sensing motor without a torque constant: converting raises, as per servo.
        self._unusable = next(
            (x for x in m if x.torque_sensing == "current" and x.torque_per_amp_N_m_A <= 0.0), None
        )

    @classmethod
    def of(cls, robot: Robot) -> ServoGroup:
        """The servos of every actuated joint of ``robot``, in joint order."""
        return cls([robot.servo(j) for j in robot.joint_names], robot.motors)

    def torque_raw_to_N_m(self, raw: ArrayLike) -> FloatArray:
        """Address-126 registers ``(..., n)`` to joint torques, each by its motor's sensing
        (the values of :func:`torque_raw_to_N_m` per servo).

        Raises:
            RobotConfigError: A current-sensing motor has no current-to-torque constant.
        """
        if not self._any_current:
            return _load_torque(self._scale, self._stall, raw)
        if self._unusable is not None:
            _torque_per_amp(self._unusable)
        current = _current_torque(self._scale, self._current_unit, self._per_amp, self._offset, raw)
        if self._all_current:
            return current
        return np.where(self._is_current, current, _load_torque(self._scale, self._stall, raw))


def _one_servo(servo: Servo | ServoGroup, index: tuple[int, ...]) -> Servo:
    """The servo behind element ``index`` of values converted with ``servo``."""
    return servo.servos[index[-1]] if isinstance(servo, ServoGroup) else servo


# ----------------------------------------------------------------------------------- position
def rad_to_ticks(servo: Servo | ServoGroup, q_rad: ArrayLike, *, clip: bool = False) -> IntArray:
    """Joint angle to Goal Position ticks.

    ``ticks = 2048 + direction * gear * (q - zero_offset) * 4096 / (2 pi)``, rounded.

    Args:
        servo: The joint's servo (direction, zero offset, gear), or a :class:`ServoGroup`.
        q_rad: Joint angle(s), rad, any shape (last axis = the group's joints for a group).
        clip: Clip to 0..4095 instead of raising.

    Raises:
        LimitError: A tick falls outside 0..4095 (position mode) and ``clip`` is False.
    """
    q = np.asarray(q_rad, dtype=float)
    t = CENTER_TICK + servo.direction * servo.gear * (q - servo.zero_offset_rad) / RAD_PER_TICK
    ticks = np.rint(t).astype(np.int64)
    if clip:
        # minimum(maximum()) is np.clip without its Python-level dispatch (same values).
        return np.minimum(np.maximum(ticks, TICK_MIN), TICK_MAX)
    outside = (ticks < TICK_MIN) | (ticks > TICK_MAX)
    if outside.any():
        where = tuple(int(i) for i in np.argwhere(outside)[0])
        one = _one_servo(servo, where)
        lo, hi = ticks_range_rad(one)
        bad = np.broadcast_to(q, ticks.shape)[where]
        raise LimitError(
            f"{one.joint} = {float(bad):.4f} rad is outside the servo's position range "
            f"[{lo:.4f}, {hi:.4f}] rad (ticks 0..4095)",
            value=float(bad),
            allowed=(lo, hi),
            where=one.joint,
        )
    return ticks


def ticks_to_rad(servo: Servo | ServoGroup, ticks: ArrayLike) -> FloatArray:
    """Present/Goal Position ticks to the joint angle, rad (inverse of :func:`rad_to_ticks`)."""
    t = np.asarray(ticks, dtype=float)
    return servo.direction * (t - CENTER_TICK) * RAD_PER_TICK / servo.gear + servo.zero_offset_rad


def ticks_range_rad(servo: Servo) -> tuple[float, float]:
    """The joint range ``(min, max)`` in rad that ticks 0..4095 can express."""
    a, b = ticks_to_rad(servo, np.array([TICK_MIN, TICK_MAX]))
    return (float(min(a, b)), float(max(a, b)))


# ----------------------------------------------------------------------------------- velocity
def velocity_raw_to_rad_s(servo: Servo | ServoGroup, raw: ArrayLike) -> FloatArray:
    """Present Velocity (signed, 0.229 rpm/unit) to the joint rate, rad/s."""
    v = np.asarray(raw, dtype=float)
    return servo.direction * v * VELOCITY_UNIT_RAD_S / servo.gear


def rad_s_to_velocity_raw(servo: Servo | ServoGroup, qd_rad_s: ArrayLike) -> IntArray:
    """Joint rate (rad/s) to the signed velocity register value (rounded)."""
    qd = np.asarray(qd_rad_s, dtype=float)
    return np.rint(servo.direction * servo.gear * qd / VELOCITY_UNIT_RAD_S).astype(np.int64)


# ------------------------------------------------------------------------------------- torque
def load_raw_to_N_m(servo: Servo | ServoGroup, motor: MotorModel, raw: ArrayLike) -> FloatArray:
    """Present Load (signed, 0.1 % of stall torque) to the joint torque, N*m."""
    return _load_torque(servo.direction * servo.gear, motor.stall_torque_N_m, raw)


def _load_torque(scale: Factor, stall_torque_N_m: Factor, raw: ArrayLike) -> FloatArray:
    """``scale * load * stall`` with ``scale = direction * gear`` (per servo or per joint)."""
    load = np.asarray(raw, dtype=float) * LOAD_UNIT
    return scale * load * stall_torque_N_m


def N_m_to_load_raw(servo: Servo | ServoGroup, motor: MotorModel, tau_N_m: ArrayLike) -> IntArray:
    """Joint torque to Present Load units, rounded and saturated at +-1000 (100 %)."""
    tau_motor = np.asarray(tau_N_m, dtype=float) / (servo.direction * servo.gear)
    raw = np.rint(tau_motor / motor.stall_torque_N_m / LOAD_UNIT).astype(np.int64)
    return np.clip(raw, -LOAD_MAX, LOAD_MAX)


def current_raw_to_A(motor: MotorModel, raw: ArrayLike) -> FloatArray:
    """Present Current (signed units) to amperes."""
    return np.asarray(raw, dtype=float) * motor.current_unit_A


def current_raw_to_N_m(servo: Servo | ServoGroup, motor: MotorModel, raw: ArrayLike) -> FloatArray:
    """Present Current to the joint torque, N*m: ``tau = sign(I) * max(0, k |I| + b)``.

    Raises:
        RobotConfigError: The motor has no current-to-torque constant (torque_per_amp = 0).
    """
    k = _torque_per_amp(motor)
    return _current_torque(
        servo.direction * servo.gear, motor.current_unit_A, k, motor.torque_offset_N_m, raw
    )


def _current_torque(
    scale: Factor, current_unit_A: Factor, k: Factor, b: Factor, raw: ArrayLike
) -> FloatArray:
    """``scale * sign(I) * max(0, k |I| + b)`` with ``I = raw * unit``, ``scale = dir * gear``."""
    current = np.asarray(raw, dtype=float) * current_unit_A
    tau_motor = np.sign(current) * np.maximum(0.0, k * np.abs(current) + b)
    return scale * tau_motor


def N_m_to_current_raw(
    servo: Servo | ServoGroup, motor: MotorModel, tau_N_m: ArrayLike
) -> IntArray:
    """Joint torque to Present Current units (inverse of :func:`current_raw_to_N_m`).

    ``|I| = (|tau| - b) / k`` for tau != 0 and I = 0 for tau = 0; inside the deadband the
    model has no unique inverse, so a tiny torque maps to the deadband edge ``-b / k``.
    Saturates at the motor's stall current.
    """
    k = _torque_per_amp(motor)
    tau_motor = np.asarray(tau_N_m, dtype=float) / (servo.direction * servo.gear)
    amps = np.where(
        tau_motor == 0.0,
        0.0,
        np.sign(tau_motor) * (np.abs(tau_motor) - motor.torque_offset_N_m) / k,
    )
    amps = np.clip(amps, -motor.stall_current_A, motor.stall_current_A)
    return np.rint(amps / motor.current_unit_A).astype(np.int64)


def torque_raw_to_N_m(servo: Servo | ServoGroup, motor: MotorModel, raw: ArrayLike) -> FloatArray:
    """Address-126 register (Load or Current, by ``motor.torque_sensing``) to joint torque, N*m."""
    if motor.torque_sensing == "current":
        return current_raw_to_N_m(servo, motor, raw)
    return load_raw_to_N_m(servo, motor, raw)


def N_m_to_torque_raw(servo: Servo | ServoGroup, motor: MotorModel, tau_N_m: ArrayLike) -> IntArray:
    """Joint torque to the address-126 register value the servo would report."""
    if motor.torque_sensing == "current":
        return N_m_to_current_raw(servo, motor, tau_N_m)
    return N_m_to_load_raw(servo, motor, tau_N_m)


def _torque_per_amp(motor: MotorModel) -> float:
    if motor.torque_per_amp_N_m_A <= 0.0:
        raise RobotConfigError(
            f"motor {motor.model_number}: torque_per_amp_N_m_A = {motor.torque_per_amp_N_m_A} "
            "must be > 0 to convert current to torque",
            value=motor.torque_per_amp_N_m_A,
            allowed="> 0",
            where="torque_per_amp_N_m_A",
        )
    return motor.torque_per_amp_N_m_A


# ----------------------------------------------------------------------- PWM, voltage, temperature
def pwm_raw_to_duty(raw: ArrayLike) -> FloatArray:
    """PWM register (signed, 885 = 100 %) to duty in [-1, 1] (not clipped)."""
    return np.asarray(raw, dtype=float) / PWM_FULL


def duty_to_pwm_raw(duty: ArrayLike) -> IntArray:
    """Duty in [-1, 1] to the PWM register value, rounded and clipped to +-885."""
    raw = np.rint(np.asarray(duty, dtype=float) * PWM_FULL).astype(np.int64)
    return np.clip(raw, -PWM_FULL, PWM_FULL)


def voltage_raw_to_V(raw: ArrayLike) -> FloatArray:
    """Present Input Voltage (0.1 V/unit) to volts."""
    return np.asarray(raw, dtype=float) * VOLTAGE_UNIT_V


def V_to_voltage_raw(volts: ArrayLike) -> IntArray:
    """Volts to Present Input Voltage units (rounded)."""
    return np.rint(np.asarray(volts, dtype=float) / VOLTAGE_UNIT_V).astype(np.int64)


def temperature_raw_to_C(raw: ArrayLike) -> FloatArray:
    """Present Temperature (1 C/unit) to degrees Celsius."""
    return np.asarray(raw, dtype=float) * TEMPERATURE_UNIT_C


def C_to_temperature_raw(celsius: ArrayLike) -> IntArray:
    """Degrees Celsius to Present Temperature units (rounded)."""
    return np.rint(np.asarray(celsius, dtype=float) / TEMPERATURE_UNIT_C).astype(np.int64)


# -------------------------------------------------------------------------------------- gains
@dataclass(frozen=True)
class GainClamp:
    """Position gains after clamping to the register range, with what was changed.

    Attributes:
        p, i, d: Register values that fit 0..16383.
        clamped: Human-readable notes, one per clamped gain (empty if none was changed).
    """

    p: int
    i: int
    d: int
    clamped: tuple[str, ...] = ()


def clamp_gains(p: int, i: int, d: int, *, where: str = "") -> GainClamp:
    """Clamp Position P/I/D gain registers to 0..16383 and report each change.

    Example: the authors' Forbal-2 q21 has D = 18000; the register takes at most 16383.
    """
    out: dict[str, int] = {}
    notes: list[str] = []
    for name, value in (("p", p), ("i", i), ("d", d)):
        v = int(min(max(int(value), GAIN_MIN), GAIN_MAX))
        if v != int(value):
            prefix = f"{where}: " if where else ""
            notes.append(
                f"{prefix}position {name.upper()} gain {int(value)} clamped to {v} "
                f"(register range {GAIN_MIN}..{GAIN_MAX})"
            )
        out[name] = v
    return GainClamp(p=out["p"], i=out["i"], d=out["d"], clamped=tuple(notes))


def gains_to_si(p: ArrayLike, i: ArrayLike, d: ArrayLike) -> tuple[FloatArray, ...]:
    """Register gains to controller gains ``(K_PP, K_PI, K_PD) = (P/128, I/65536, D/16)``."""
    return (
        np.asarray(p, dtype=float) / P_GAIN_SCALE,
        np.asarray(i, dtype=float) / I_GAIN_SCALE,
        np.asarray(d, dtype=float) / D_GAIN_SCALE,
    )


# ------------------------------------------------------------------------------------ lookups
def servo_and_motor(robot: Robot, joint: str) -> tuple[Servo, MotorModel]:
    """The servo of ``joint`` and its motor data."""
    servo = robot.servo(joint)
    return servo, robot.motors[servo.model]
