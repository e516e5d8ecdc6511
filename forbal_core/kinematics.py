"""Closed-form inverse and forward kinematics of Forbal-2 and Forbal-5, with reachability reasons.

Poses and joints (see ``docs/kinematics.md``):

* Forbal-2: pose ``(..., 2) = (x, z)`` of the tool point ``p_e`` in frame O, metres; joints
  ``(..., 2) = (q11, q21)`` rad in the paper's convention (``a11 = -q11``, ``a21 = q21``).
* Forbal-5: pose ``(..., 5) = (x, y, z, pitch, yaw)`` of the implement point (joint 4) in O,
  metres and radians; joints ``(q0, q11, q21, q3, q4)``. ``pitch = -q11 - q3`` is the EE-motor
  angle in the five-bar plane (from x_B towards z_B) and ``yaw = q0 + q4``: the authors' built arm
  (forbal5.cpp: ``q3 = -q11 - pitch``, ``q4 = yaw - q0``); both are wrapped into (-pi, pi].

IK is the paper's closed form (section "Inverse Kinematic Model") with its typos corrected: with
``p_be = p_e - p_b``, ``theta_be = atan2(p_be_z, p_be_x)``, L = l + l_e,
``beta = acos((l^2 + L^2 - |p_be|^2) / (2 l L))``,
``gamma = acos((|p_be|^2 + l^2 - L^2) / (2 l |p_be|))`` (the paper squares |p_be| here: a typo),
``q21 = gamma + theta_be``, ``q11 = pi - beta - q21`` and ``q12 = q22 = pi - beta``. This is the one
branch with ``q11 + q21 > 0``. Every joint axis is along y, so the planes the links sit in (y
offsets) do not enter x and z: the planar solution is exact there. On Forbal-5 the implement
point sits ``y4 = geometry.implement_y_m`` (authors' arm: +2.1 mm) to the side of the mount's
radial plane, so ``q0 = atan2(y, x) - atan2(y4, sqrt(x^2 + y^2 - y4^2))`` (the authors' planar IK
uses ``atan2(y, x)`` and misses the point by |y4| sideways); the pitched implement offset is then
removed to get joint 3, and ``q3 = -q11 - pitch``, ``q4 = yaw - q0``.

The forward model is the one of :mod:`forbal_core.frames` written out in closed form for speed;
``tests/core/test_kinematics.py`` checks that both agree to round-off.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from forbal_core.errors import KinematicsError
from forbal_core.frames import frame_motion
from forbal_core.robot import Robot

Array = NDArray[np.float64]

#: Joint values may exceed a limit by this much (round-off of fk -> ik at a limit), rad.
LIMIT_TOL_RAD = 1e-9
#: Distances may exceed the reach range by this much before a pose is out of reach, m.
REACH_TOL_M = 1e-12
#: Default singular-pitch tolerance: |cos(pitch)| below this is singular (see module docs).
SINGULAR_PITCH_COS = 1e-6
#: Implement points closer than this to the mount axis (x = y = 0) leave q0 undefined, m.
AXIS_TOL_M = 1e-9
#: Poses are solved in chunks of this many to keep the temporaries in cache.
_CHUNK = 1 << 15
_TWO_PI = 2.0 * np.pi


# Plain ints of the reasons for the hot loops (enum attribute access is slow).
_OK, _OUT_OF_REACH, _JOINT_LIMIT, _SINGULAR_PITCH, _NOT_FINITE = range(5)


class Reason(enum.IntEnum):
    """Why a pose or joint configuration is (not) reachable."""

    OK = 0
    OUT_OF_REACH = 1
    JOINT_LIMIT = 2
    SINGULAR_PITCH = 3
    NOT_FINITE = 4


def wrap_angle(a: ArrayLike) -> Array:
    """Angles wrapped into (-pi, pi], same shape, rad."""
    a = np.asarray(a, dtype=float)
    return a + _TWO_PI * np.floor((np.pi - a) / _TWO_PI)


def _limit_table(robot: Robot) -> tuple[tuple[str, ...], Array]:
    """Names and ``(n_joints + 2, 2)`` limits of the actuated joints followed by q12, q22."""
    names = (*robot.joint_names, "q12", "q22")
    lim = np.array([robot.joint_limits_rad[n] for n in names], dtype=float)
    return names, lim


@dataclass(frozen=True)
class Reachability:
    """Per-pose (or per-configuration) result of a reachability or joint-limit check.

    Attributes:
        q: ``(..., n_joints)`` rad. NaN where no solution exists (out of reach, not finite, on
            the mount axis); the computed joints where a limit or the singular pitch fails.
        ok: ``(...,)`` bool, True where the reason is OK.
        reason: ``(...,)`` int8 :class:`Reason` codes.
        joint: ``(...,)`` int8 index into ``robot.joint_names + ("q12", "q22")`` of the first
            violated limit, -1 if none.
        names: ``robot.joint_names + ("q12", "q22")``.
        limits_rad: ``(n_joints + 2, 2)`` limits in the order of ``names``.
        poses: The poses checked ``(..., n_pose)``, or None for a joint check.
        axes: Names of the pose components (``robot.pose_axes``).
        reach_m: ``(...,)`` distance from p_b to p_e (Forbal-5: to joint 3), m, or None.
        reach_range_m: ``(min, max)`` of that distance the five-bar can make, m.
        axis_offset_m: Forbal-5: how far the implement point sits beside the mount's radial
            plane (``geometry.implement_y_m``), m; points nearer the mount axis are out of reach.
    """

    q: Array
    ok: NDArray[np.bool_]
    reason: NDArray[np.int8]
    joint: NDArray[np.int8]
    names: tuple[str, ...] = ()
    limits_rad: Array | None = None
    poses: Array | None = None
    axes: tuple[str, ...] = ()
    reach_m: Array | None = None
    reach_range_m: tuple[float, float] | None = None
    axis_offset_m: float = 0.0

    def first_failure(self) -> int | None:
        """Flat index of the first entry that is not OK, or None if all are."""
        bad = np.flatnonzero(~self.ok.ravel())
        return int(bad[0]) if bad.size else None

    def describe(self, index: int) -> str:
        """One line explaining entry ``index`` (flat), e.g.
        ``"pose 12 (x=0.5 m, z=0.3 m): joint limit q21 = 1.31 rad outside [-1.5, 1.28]"``."""
        shape = self.ok.shape
        pos = np.unravel_index(index, shape) if shape else ()
        reason = Reason(int(self.reason[pos]))
        q = self.q[pos]
        if self.poses is not None:
            p = self.poses[pos]
            units = ["rad" if a in ("pitch", "yaw") else "m" for a in self.axes]
            vals = ", ".join(
                f"{a}={v:.6g} {u}" for a, v, u in zip(self.axes, p, units, strict=True)
            )
            head = f"pose {index} ({vals})"
        else:
            vals = ", ".join(f"{n}={v:.6g}" for n, v in zip(self.names, q, strict=False))
            head = f"configuration {index} ({vals} rad)"
        if reason is Reason.OK:
            return f"{head}: reachable"
        if reason is Reason.NOT_FINITE:
            return f"{head}: not finite (NaN or inf)"
        if reason is Reason.OUT_OF_REACH:
            if self.reach_m is not None and self.reach_range_m is not None:
                d = float(self.reach_m[pos])
                lo, hi = self.reach_range_m
                what = "joint 3" if "pitch" in self.axes else "p_e"
                if self._on_axis(p if self.poses is not None else None):
                    if self.axis_offset_m == 0.0:
                        return f"{head}: out of reach (on the mount axis x = y = 0)"
                    return (
                        f"{head}: out of reach: {float(np.hypot(p[0], p[1])):.6g} m from the "
                        f"mount axis x = y = 0, less than the {abs(self.axis_offset_m):.6g} m the "
                        "implement point sits beside the five-bar's radial plane"
                    )
                return (
                    f"{head}: out of reach: |{what} - p_b| = {d:.6g} m "
                    f"outside [{lo:.6g}, {hi:.6g}] m"
                )
            return f"{head}: out of reach"
        if reason is Reason.SINGULAR_PITCH:
            if self.poses is not None and self._on_axis(self.poses[pos]):
                return f"{head}: singular: implement point on the mount axis (q0 undefined)"
            pitch = float(self.poses[pos][3]) if self.poses is not None else float("nan")
            return (
                f"{head}: singular pitch {pitch:.6g} rad (joint-4 axis horizontal, "
                f"|cos(pitch)| = {abs(np.cos(pitch)):.2g}; yaw is no heading about z)"
            )
        j = int(self.joint[pos])
        assert self.limits_rad is not None
        lo, hi = self.limits_rad[j]
        n = len(self.names) - 2
        i11 = self.names.index("q11")
        value = float(q[j]) if j < n else float(q[i11] + q[i11 + 1])
        return f"{head}: joint limit {self.names[j]} = {value:.6g} rad outside [{lo:g}, {hi:g}]"

    def _on_axis(self, p: Array | None) -> bool:
        if p is None or p.shape[-1] != 5:
            return False
        return bool(np.hypot(p[0], p[1]) < max(AXIS_TOL_M, abs(self.axis_offset_m)))


# ------------------------------------------------------------------------------------ helpers
def _as_array(robot: Robot, a: ArrayLike, n: int, what: str) -> Array:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != n:
        axes = robot.pose_axes if what == "poses" else robot.joint_names
        raise KinematicsError(
            f"{what} must have shape (..., {n}) for {robot.name} ({', '.join(axes)}), "
            f"got {arr.shape}",
            value=list(arr.shape),
            allowed=n,
            where=what,
        )
    return arr


def _planar_ik(
    dx: Array, dz: Array, l: float, L: float, out_q11: Array, out_q21: Array
) -> tuple[Array, NDArray[np.bool_]]:
    """Five-bar IK for ``p_be = (dx, dz)`` (1-D). Writes q11, q21; returns |p_be| and in-reach."""
    r2 = dx * dx + dz * dz
    r = np.sqrt(r2)
    inreach = (r >= abs(L - l) - REACH_TOL_M) & (r <= l + L + REACH_TOL_M) & (r > 0.0)
    # q22 = pi - beta = acos(-cos beta); gamma by the corrected cosine rule.
    c_q22 = (r2 - (l * l + L * L)) / (2.0 * l * L)
    with np.errstate(divide="ignore", invalid="ignore"):
        c_gamma = (r2 + (l * l - L * L)) / (2.0 * l * r)
    np.minimum(np.maximum(c_q22, -1.0, out=c_q22), 1.0, out=c_q22)
    np.minimum(np.maximum(c_gamma, -1.0, out=c_gamma), 1.0, out=c_gamma)
    q22 = np.arccos(c_q22)
    q21 = np.arccos(c_gamma)
    q21 += np.arctan2(dz, dx)
    # Wrap q21 into (-pi, pi]: gamma in [0, pi] and theta_be in (-pi, pi].
    q21 -= _TWO_PI * (q21 > np.pi)
    q11 = q22 - q21
    q11 += _TWO_PI * (q11 <= -np.pi)
    q11 -= _TWO_PI * (q11 > np.pi)
    out_q11[:] = q11
    out_q21[:] = q21
    return r, inreach


def _check_limits(
    q: Array, lim: Array, i11: int, reason: NDArray[np.int8], joint: NDArray[np.int8]
) -> None:
    """Mark JOINT_LIMIT (and the first violated joint) where ``reason`` is still OK (1-D)."""
    n = q.shape[-1]
    viol = (q < lim[:n, 0] - LIMIT_TOL_RAD) | (q > lim[:n, 1] + LIMIT_TOL_RAD)
    s = q[:, i11] + q[:, i11 + 1]
    (lo12, hi12), (lo22, hi22) = lim[n], lim[n + 1]
    low = s < max(lo12, lo22) - LIMIT_TOL_RAD
    high = s > min(hi12, hi22) + LIMIT_TOL_RAD
    actuated = viol.any(axis=1)
    bad = (actuated | low | high) & (reason == _OK)
    if not bad.any():
        return
    # Passive: report the joint whose limit binds (q22 on ties); actuated joints come first.
    passive = np.where(low, n if lo12 > lo22 else n + 1, n if hi12 < hi22 else n + 1)
    first = np.where(actuated, viol.argmax(axis=1), passive)
    reason[bad] = _JOINT_LIMIT
    joint[bad] = first[bad]


# ------------------------------------------------------------------------------------ forward
def fk(robot: Robot, q: ArrayLike) -> Array:
    """Forward kinematics.

    Args:
        robot: The robot model.
        q: Joints ``(..., n_joints)`` rad.

    Returns:
        Poses ``(..., n_pose)``: Forbal-2 ``(x, z)`` of p_e in O, m; Forbal-5
        ``(x, y, z, pitch, yaw)`` of the implement point, m and rad (angles in (-pi, pi]).
    """
    q = _as_array(robot, q, robot.n_joints, "q")
    g = robot.geometry
    l, L = g.link_length_m, g.link_length_m + g.tool_extension_m
    pbx, pbz = g.base_point_m
    i11 = robot.joint_names.index("q11")
    a11, a21 = -q[..., i11], q[..., i11 + 1]
    X = pbx + l * np.cos(a21) + L * np.cos(a11)
    Z = pbz + l * np.sin(a21) + L * np.sin(a11)
    if not robot.is_spatial:
        return np.stack([X, Z], axis=-1)
    mx, _, mz = g.implement_offset_m
    Y = g.implement_y_m
    am = -q[..., 1] - q[..., 3]
    ca, sa = np.cos(am), np.sin(am)
    X = X + mx * ca - mz * sa
    Z = Z + mx * sa + mz * ca
    q0 = q[..., 0]
    c0, s0 = np.cos(q0), np.sin(q0)
    return np.stack(
        [X * c0 - Y * s0, X * s0 + Y * c0, Z, wrap_angle(am), wrap_angle(q0 + q[..., 4])],
        axis=-1,
    )


def jacobian(robot: Robot, q: ArrayLike) -> Array:
    """Analytic Jacobian d pose / d q, shape ``(..., n_pose, n_joints)`` (m/rad and rad/rad)."""
    q = _as_array(robot, q, robot.n_joints, "q")
    g = robot.geometry
    l, L = g.link_length_m, g.link_length_m + g.tool_extension_m
    i11 = robot.joint_names.index("q11")
    a11, a21 = -q[..., i11], q[..., i11 + 1]
    # Columns of the planar point (X, Z) in the five-bar plane.
    dX11, dZ11 = L * np.sin(a11), -L * np.cos(a11)
    dX21, dZ21 = -l * np.sin(a21), l * np.cos(a21)
    if not robot.is_spatial:
        J = np.empty((*q.shape[:-1], 2, 2))
        J[..., 0, 0], J[..., 1, 0] = dX11, dZ11
        J[..., 0, 1], J[..., 1, 1] = dX21, dZ21
        return J
    pbx = g.base_point_m[0]
    mx, _, mz = g.implement_offset_m
    Y = g.implement_y_m
    am = -q[..., 1] - q[..., 3]
    ca, sa = np.cos(am), np.sin(am)
    ox, oz = mx * ca - mz * sa, mx * sa + mz * ca  # pitched implement offset
    X = pbx + l * np.cos(a21) + L * np.cos(a11) + ox
    dX3, dZ3 = oz, -ox  # d(offset)/dq3, with d(pitch)/dq3 = -1
    c0, s0 = np.cos(q[..., 0]), np.sin(q[..., 0])
    J = np.zeros((*q.shape[:-1], 5, 5))
    J[..., 0, 0], J[..., 1, 0] = -X * s0 - Y * c0, X * c0 - Y * s0
    for k, (dX, dZ) in ((1, (dX11 + dX3, dZ11 + dZ3)), (2, (dX21, dZ21)), (3, (dX3, dZ3))):
        J[..., 0, k], J[..., 1, k], J[..., 2, k] = dX * c0, dX * s0, dZ
    J[..., 3, 1], J[..., 3, 3] = -1.0, -1.0
    J[..., 4, 0], J[..., 4, 4] = 1.0, 1.0
    return J


def passive_joints(robot: Robot, q: ArrayLike) -> Array:
    """Passive joints ``(..., 2) = (q12, q22)``, both equal to the interior angle q11 + q21."""
    q = _as_array(robot, q, robot.n_joints, "q")
    i11 = robot.joint_names.index("q11")
    s = q[..., i11] + q[..., i11 + 1]
    return np.stack([s, s], axis=-1)


def joint_positions(robot: Robot, q: ArrayLike) -> dict[str, Array]:
    """Positions of every joint for drawing, from :func:`forbal_core.frames.frame_motion`.

    The links sit in two planes (``geometry.joint_y_m``) and p_c in a third, so a joint shaft
    has one point per plane it passes through.

    Returns:
        ``{name: (..., 3) m in O}`` for ``p_b`` (joint 11, plane of links 11/12), ``p_b21``
        (joint 21, plane of links 21/22), ``j12`` (joint 12, end of link 11), ``j22`` (joint 22,
        end of link 21), ``p_c`` (closed-loop point, the ``ee`` frame origin), ``p_c12`` and
        ``p_c22`` (the closing joint where it meets link 12 / link 22), ``p_e`` (tool point /
        joint 3) and, on Forbal-5, ``joint4`` (the implement point).
    """
    q = _as_array(robot, q, robot.n_joints, "q")
    f = frame_motion(robot, q)
    g = robot.geometry
    l = g.link_length_m

    def along(frame: str, x: float, y: float = 0.0) -> Array:
        return f[frame].p + np.einsum("...ij,j->...i", f[frame].R, np.array([x, y, 0.0]))

    out = {
        "p_b": f["link11"].p,
        "p_b21": f["link21"].p,
        "j12": f["link12"].p,
        "j22": f["link22"].p,
        "p_c": f["ee"].p,
        "p_c12": along("link12", l),
        "p_c22": along("link22", l),
    }
    if robot.is_spatial:
        out["p_e"] = f["motor"].p
        out["joint4"] = f["implement"].p
    else:
        out["p_e"] = along("ee", g.tool_extension_m, g.tool_y_offset_m)
    return out


# ------------------------------------------------------------------------------------ inverse
def reachability(
    robot: Robot, poses: ArrayLike, *, singular_pitch_cos: float = SINGULAR_PITCH_COS
) -> Reachability:
    """Solve the closed-form IK for every pose and say which are reachable and why not.

    Never raises for unreachable poses (only for a wrongly shaped array).

    Args:
        robot: The robot model.
        poses: ``(..., n_pose)`` (m, rad), see the module docstring.
        singular_pitch_cos: Forbal-5 poses with ``|cos(pitch)|`` below this are
            ``SINGULAR_PITCH`` (the joint-4 axis is horizontal, so yaw turns about no vertical
            axis). Pass 0 to accept them.

    Returns:
        A :class:`Reachability`. Reasons are checked in the order NOT_FINITE, OUT_OF_REACH
        (including a Forbal-5 implement point on the mount axis that the arm cannot reach),
        JOINT_LIMIT (first violated actuated joint in ``names`` order, then q12/q22), and
        SINGULAR_PITCH (horizontal joint-4 axis, or a point on the mount axis where q0 is
        undefined) for poses that pass every other check.
    """
    n_pose = len(robot.pose_axes)
    P = _as_array(robot, poses, n_pose, "poses")
    shape = P.shape[:-1]
    flat = P.reshape(-1, n_pose)
    m = flat.shape[0]
    n = robot.n_joints
    q = np.empty((m, n))
    r = np.empty(m)
    reason = np.zeros(m, dtype=np.int8)
    joint = np.full(m, -1, dtype=np.int8)
    names, lim = _limit_table(robot)
    g = robot.geometry
    l, L = g.link_length_m, g.link_length_m + g.tool_extension_m
    pbx, pbz = g.base_point_m
    i11 = 1 if robot.is_spatial else 0
    for s in range(0, m, _CHUNK):
        e = min(s + _CHUNK, m)
        c, qc, rs = flat[s:e], q[s:e], reason[s:e]
        finite: NDArray[np.bool_] = np.asarray(np.isfinite(c).all(axis=1))
        if robot.is_spatial:
            inreach, singular, on_axis = _ik5_chunk(robot, c, qc, r[s:e], singular_pitch_cos)
        else:
            rr, inreach = _planar_ik(c[:, 0] - pbx, c[:, 1] - pbz, l, L, qc[:, 0], qc[:, 1])
            r[s:e] = rr
        rs[~inreach] = _OUT_OF_REACH
        rs[~finite] = _NOT_FINITE
        qc[rs != _OK] = np.nan
        _check_limits(qc, lim, i11, rs, joint[s:e])
        if robot.is_spatial:
            rs[singular & (rs == _OK)] = _SINGULAR_PITCH
            qc[on_axis] = np.nan  # q0 is undefined there
    return Reachability(
        q=q.reshape(*shape, n),
        ok=(reason == _OK).reshape(shape),
        reason=reason.reshape(shape),
        joint=joint.reshape(shape),
        names=names,
        limits_rad=lim,
        poses=P,
        axes=robot.pose_axes,
        reach_m=r.reshape(shape),
        reach_range_m=(abs(L - l), l + L),
        axis_offset_m=g.implement_y_m if robot.is_spatial else 0.0,
    )


def _ik5_chunk(
    robot: Robot, c: Array, q: Array, r: Array, singular_pitch_cos: float
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """Forbal-5 IK of a 1-D chunk of poses into ``q`` and ``r``.

    Returns:
        (in reach, singular (horizontal joint-4 axis or on the mount axis), on the mount axis).
    """
    g = robot.geometry
    l, L = g.link_length_m, g.link_length_m + g.tool_extension_m
    pbx, pbz = g.base_point_m
    mx, _, mz = g.implement_offset_m
    y4 = g.implement_y_m
    x, y, z, pitch, yaw = c.T
    # The implement point is at (X, y4) in the mount frame: X^2 + y4^2 = x^2 + y^2.
    rho = np.hypot(x, y)
    beside = rho * rho - y4 * y4
    X = np.sqrt(np.maximum(beside, 0.0))
    q0 = wrap_angle(np.arctan2(y, x) - np.arctan2(y4, X))
    cp, sp = np.cos(pitch), np.sin(pitch)
    # Joint 3 = implement point minus the pitched offset P(pitch) p_me (paper eq. for _B p_Om).
    dx = X - (mx * cp - mz * sp) - pbx
    dz = z - (mx * sp + mz * cp) - pbz
    q11, q21 = q[:, 1], q[:, 2]
    rr, inreach = _planar_ik(dx, dz, l, L, q11, q21)
    r[:] = rr
    q[:, 0] = q0
    q[:, 3] = wrap_angle(-q11 - pitch)  # the authors' q21 - q22 - pitch
    q[:, 4] = wrap_angle(yaw - q0)
    # Closer to the mount axis than the side offset: no mount angle puts the point there.
    inreach &= beside >= -REACH_TOL_M
    on_axis = rho < max(AXIS_TOL_M, abs(y4))
    singular = (np.abs(cp) < singular_pitch_cos) | on_axis
    return inreach, singular, on_axis


def ik(robot: Robot, poses: ArrayLike, *, singular_pitch_cos: float = SINGULAR_PITCH_COS) -> Array:
    """Strict closed-form inverse kinematics.

    Args:
        robot: The robot model.
        poses: ``(..., n_pose)`` (m, rad).
        singular_pitch_cos: See :func:`reachability`.

    Returns:
        Joints ``(..., n_joints)`` rad inside the limits (angles wrapped into (-pi, pi]).

    Raises:
        KinematicsError: Some pose is not reachable; the message names the first one (flat
            index, its values and the reason); ``where`` is ``"pose <index>"``.
    """
    res = reachability(robot, poses, singular_pitch_cos=singular_pitch_cos)
    bad = res.first_failure()
    if bad is not None:
        _raise(res, bad, robot)
    return res.q


def check_joints(robot: Robot, q: ArrayLike) -> Reachability:
    """Joint-limit check of joint configurations ``(..., n_joints)`` rad (no wrapping).

    Reasons: NOT_FINITE, JOINT_LIMIT (with the first violated joint; the passive q12/q22 limits
    apply to q11 + q21) or OK.
    """
    Q = _as_array(robot, q, robot.n_joints, "q")
    shape = Q.shape[:-1]
    flat = Q.reshape(-1, robot.n_joints)
    names, lim = _limit_table(robot)
    reason = np.zeros(flat.shape[0], dtype=np.int8)
    joint = np.full(flat.shape[0], -1, dtype=np.int8)
    reason[~np.isfinite(flat).all(axis=1)] = _NOT_FINITE
    _check_limits(flat, lim, 1 if robot.is_spatial else 0, reason, joint)
    return Reachability(
        q=Q,
        ok=(reason == _OK).reshape(shape),
        reason=reason.reshape(shape),
        joint=joint.reshape(shape),
        names=names,
        limits_rad=lim,
    )


def _raise(res: Reachability, index: int, robot: Robot) -> None:
    n_bad = int((~res.ok).sum())
    more = f" ({n_bad - 1} more unreachable)" if n_bad > 1 else ""
    pos = np.unravel_index(index, res.ok.shape) if res.ok.shape else ()
    j, reason = int(res.joint[pos]), int(res.reason[pos])
    # The range the offending quantity must lie in: reach distance or the violated limit.
    allowed: tuple[float, float] | None = None
    if reason == _OUT_OF_REACH:
        allowed = res.reach_range_m
    elif j >= 0 and res.limits_rad is not None:
        allowed = (float(res.limits_rad[j, 0]), float(res.limits_rad[j, 1]))
    value = res.poses[pos].tolist() if res.poses is not None else res.q[pos].tolist()
    raise KinematicsError(
        f"{robot.name}: {res.describe(index)}{more}",
        value=value,
        allowed=allowed,
        where=f"pose {index}",
    )
