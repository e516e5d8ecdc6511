"""Poses and motion of every frame of a Forbal arm: the one geometric model everything uses.

Kinematics (joint positions for drawing), force balance (centre of mass) and dynamics (body
accelerations) all read the frames computed here, so they cannot disagree.

Because the base joints share an axis and the links are equal, the five-bar is a parallelogram:
link 12 stays parallel to link 21 and link 22 parallel to link 11. Every frame is then a simple
function of the two absolute link angles ``a11 = -q11`` and ``a21 = q21`` (measured in the x-z
plane from +x towards +z), plus, on Forbal-5, the mount rotation ``q0`` about z and the EE-motor
joints. The links do not share a plane (the authors' arm: links 11/12 at y = -43.1 mm, links
21/22 at +43.1 mm, p_c at +2.1 mm): every origin carries its plane's y.

Frames (origin; orientation), in the mount frame B (= O on Forbal-2), with
u(a) = (cos a, 0, sin a), ``y11, y21`` the joint planes (``geometry.joint_y_m``), ``y_c`` the y of
p_c and ``e_y`` = (0, 1, 0):

* ``base``: O; identity (does not move).
* ``mount``: (0, 0, mount_height); Rz(q0) (Forbal-5 only).
* ``link11``: p_b + y11 e_y; P(a11).            ``link21``: p_b + y21 e_y; P(a21).
* ``link12``: p_b + y11 e_y + l u(a11); P(a21).  ``link22``: p_b + y21 e_y + l u(a21); P(a11).
* ``ee``: p_c = p_b + y_c e_y + l u(a21) + l u(a11); P(a11).
* ``motor``: joint 3 = p_c + l_e u(a11) + tool_y_offset e_y; P(a_m) with the pitch
  a_m = a11 - q3 = -q11 - q3 (joint 3 turns about -y: the authors' q3 = -q11 - pitch).
* ``implement``: joint 4 = joint 3 + P(a_m) p_me; P(a_m) Rz(q4) (joint 4 turns about z_M, which is
  vertical at pitch 0, so yaw = q0 + q4: the authors' q4 = yaw - q0).

where P(a) has columns x = u(a), y = (0, 1, 0), z = (-sin a, 0, cos a), i.e. the right-handed
rotation by -a about y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from forbal_core.errors import ForbalError
from forbal_core.robot import FRAMES, Robot

Array = NDArray[np.float64]
_Y = np.array([0.0, 1.0, 0.0])
_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class FrameMotion:
    """Pose and motion of one frame in frame O, batched over leading axes ``...``.

    Attributes:
        R: Orientation, shape ``(..., 3, 3)`` (columns are the frame axes in O).
        p: Origin, ``(..., 3)`` m.
        v: Origin velocity, ``(..., 3)`` m/s.
        w: Angular velocity, ``(..., 3)`` rad/s.
        a: Origin acceleration, ``(..., 3)`` m/s^2.
        alpha: Angular acceleration, ``(..., 3)`` rad/s^2.
    """

    R: Array
    p: Array
    v: Array
    w: Array
    a: Array
    alpha: Array


def _u(a: Array) -> Array:
    return np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], axis=-1)


def _n(a: Array) -> Array:
    return np.stack([-np.sin(a), np.zeros_like(a), np.cos(a)], axis=-1)


def plane_rotation(a: ArrayLike) -> Array:
    """P(a): rotation taking x to u(a) = (cos a, 0, sin a), y fixed. Shape ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=float)
    R = np.zeros((*a.shape, 3, 3))
    c, s = np.cos(a), np.sin(a)
    R[..., 0, 0] = c
    R[..., 2, 0] = s
    R[..., 1, 1] = 1.0
    R[..., 0, 2] = -s
    R[..., 2, 2] = c
    return R


def rot_z(a: ArrayLike) -> Array:
    """Right-handed rotation by ``a`` about z, shape ``(..., 3, 3)``."""
    a = np.asarray(a, dtype=float)
    R = np.zeros((*a.shape, 3, 3))
    c, s = np.cos(a), np.sin(a)
    R[..., 0, 0] = c
    R[..., 0, 1] = -s
    R[..., 1, 0] = s
    R[..., 1, 1] = c
    R[..., 2, 2] = 1.0
    return R


def _as_q(robot: Robot, q: ArrayLike, name: str = "q") -> Array:
    arr = np.asarray(q, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != robot.n_joints:
        raise ForbalError(
            f"{name} must have shape (..., {robot.n_joints}) for {robot.name} "
            f"({', '.join(robot.joint_names)}), got {arr.shape}",
            value=list(arr.shape),
            allowed=robot.n_joints,
        )
    return arr


def _split(robot: Robot, q: Array) -> dict[str, Array]:
    names = robot.joint_names
    return {n: q[..., i] for i, n in enumerate(names)}


def _cross(a: Array, b: Array) -> Array:
    # Component form: np.cross costs ~20 us per call and frame_motion makes dozens of them.
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def _matvec(R: Array, v: Array) -> Array:
    return np.einsum("...ij,...j->...i", R, v)


def frame_motion(
    robot: Robot,
    q: ArrayLike,
    qd: ArrayLike | None = None,
    qdd: ArrayLike | None = None,
) -> dict[str, FrameMotion]:
    """Pose, velocity and acceleration of every frame of ``robot``.

    Args:
        robot: The robot model.
        q: Actuated joint angles, shape ``(..., n_joints)`` rad, paper convention.
        qd: Joint velocities, same shape, rad/s (default zero).
        qdd: Joint accelerations, same shape, rad/s^2 (default zero).

    Returns:
        ``{frame name: FrameMotion}`` for every frame of the variant (see module docstring).
    """
    q = _as_q(robot, q)
    qd = np.zeros_like(q) if qd is None else np.broadcast_to(_as_q(robot, qd, "qd"), q.shape)
    qdd = np.zeros_like(q) if qdd is None else np.broadcast_to(_as_q(robot, qdd, "qdd"), q.shape)
    J, Jd, Jdd = _split(robot, q), _split(robot, qd), _split(robot, qdd)
    g = robot.geometry
    l = g.link_length_m
    le = g.tool_extension_m
    pbx, pbz = g.base_point_m
    y11, y21 = g.joint_y_m
    shape = q.shape[:-1]
    zeros3 = np.zeros((*shape, 3))

    def at_y(y: float) -> Array:
        return np.broadcast_to(np.array([pbx, y, pbz]), (*shape, 3))

    # Absolute angles and their rates in the five-bar plane.
    ang = {"a11": -J["q11"], "a21": J["q21"]}
    angd = {"a11": -Jd["q11"], "a21": Jd["q21"]}
    angdd = {"a11": -Jdd["q11"], "a21": Jdd["q21"]}
    if robot.is_spatial:
        ang["am"] = -J["q11"] - J["q3"]
        angd["am"] = -Jd["q11"] - Jd["q3"]
        angdd["am"] = -Jdd["q11"] - Jdd["q3"]

    def point(terms: list[tuple[float, str]], offset: Array) -> tuple[Array, Array, Array]:
        """Origin = offset + sum(L * u(angle)) with its velocity and acceleration in B."""
        p, v, a = offset.copy(), zeros3.copy(), zeros3.copy()
        for length, k in terms:
            u, n = _u(ang[k]), _n(ang[k])
            ad, add = angd[k][..., None], angdd[k][..., None]
            p = p + length * u
            v = v + length * ad * n
            a = a + length * (add * n - ad**2 * u)
        return p, v, a

    # Planar frames: (origin terms, orientation angle, y of the origin's plane).
    yc = g.closed_loop_y_m
    planar: dict[str, tuple[list[tuple[float, str]], str, float]] = {
        "link11": ([], "a11", y11),
        "link21": ([], "a21", y21),
        "link12": ([(l, "a11")], "a21", y11),
        "link22": ([(l, "a21")], "a11", y21),
        "ee": ([(l, "a21"), (l, "a11")], "a11", yc),
    }
    if robot.is_spatial:
        planar["motor"] = ([(l, "a21"), (l + le, "a11")], "am", g.tool_y_m)

    local: dict[str, tuple[Array, Array, Array, Array, Array, Array]] = {}
    for name, (terms, k, y) in planar.items():
        p, v, a = point(terms, at_y(y))
        R = plane_rotation(ang[k])
        w = -angd[k][..., None] * _Y
        al = -angdd[k][..., None] * _Y
        local[name] = (R, p, v, w, a, al)

    if robot.is_spatial:
        Rm, pm, vm, wm, am_, alm = local["motor"]
        pme = np.asarray(robot.geometry.implement_offset_m, dtype=float)
        r = _matvec(Rm, np.broadcast_to(pme, (*shape, 3)))
        p = pm + r
        v = vm + _cross(wm, r)
        a = am_ + _cross(alm, r) + _cross(wm, _cross(wm, r))
        zm = Rm[..., :, 2]
        q4d, q4dd = Jd["q4"][..., None], Jdd["q4"][..., None]
        w = wm + q4d * zm
        zm_dot = _cross(wm, zm)
        al = alm + q4dd * zm + q4d * zm_dot
        R = Rm @ rot_z(J["q4"])
        local["implement"] = (R, p, v, w, a, al)

    eye = np.broadcast_to(np.eye(3), (*shape, 3, 3)).copy()
    out: dict[str, FrameMotion] = {"base": FrameMotion(eye, zeros3, zeros3, zeros3, zeros3, zeros3)}
    if not robot.is_spatial:
        for name, (R, p, v, w, a, al) in local.items():
            out[name] = FrameMotion(R, p, v, w, a, al)
        return out

    # Forbal-5: everything above the base turns with the mount, Rz(q0).
    q0, q0d, q0dd = J["q0"], Jd["q0"][..., None], Jdd["q0"][..., None]
    R0 = rot_z(q0)
    w0 = q0d * _Z
    al0 = q0dd * _Z
    p0 = np.broadcast_to(np.array([0.0, 0.0, g.mount_height_m]), (*shape, 3)).copy()
    out["mount"] = FrameMotion(R0, p0, zeros3, _matvec(R0, w0), zeros3, _matvec(R0, al0))
    for name, (R, p, v, w, a, al) in local.items():
        # Rates in B, then the moving-frame (Coriolis) terms of the mount rotation.
        vB = v + _cross(w0, p)
        aB = a + _cross(al0, p) + 2.0 * _cross(w0, v) + _cross(w0, _cross(w0, p))
        wB = w + w0
        alB = al + al0 + _cross(w0, w)
        out[name] = FrameMotion(
            R0 @ R,
            _matvec(R0, p),
            _matvec(R0, vB),
            _matvec(R0, wB),
            _matvec(R0, aB),
            _matvec(R0, alB),
        )
    assert set(out) == set(FRAMES[robot.variant])
    return out


@dataclass(frozen=True)
class MassModel:
    """Every massive body as arrays (Table I bodies plus counter masses).

    Attributes:
        names: Body names (counter masses are ``cm_<link>``).
        frames: Frame each body moves with.
        mass_kg: ``(n_bodies,)``.
        com_m: ``(n_bodies, 3)`` CoM in its frame.
        inertia_kg_m2: ``(n_bodies, 3, 3)`` inertia tensor about the CoM along the frame axes.
    """

    names: tuple[str, ...]
    frames: tuple[str, ...]
    mass_kg: Array
    com_m: Array
    inertia_kg_m2: Array

    @property
    def total_mass_kg(self) -> float:
        """Sum of all masses."""
        return float(self.mass_kg.sum())


def mass_model(robot: Robot, counter_masses: str | dict[str, float] | None = None) -> MassModel:
    """Collect the bodies of ``robot`` with a counter-mass configuration.

    Args:
        robot: The robot model.
        counter_masses: ``"none"``, a set name, ``{link: kg}`` or None (the file's default).
    """
    names: list[str] = []
    frames: list[str] = []
    masses: list[float] = []
    coms: list[Array] = []
    inertias: list[Array] = []
    for name, body in robot.bodies.items():
        names.append(name)
        frames.append(body.frame)
        masses.append(body.mass_kg)
        coms.append(body.com_in_frame_m)
        inertias.append(body.inertia_in_frame_kg_m2)
    cm = robot.counter_masses
    for link, m in robot.counter_mass_set(counter_masses).items():
        if m <= 0.0:
            continue
        names.append(f"cm_{link}")
        frames.append(link)
        masses.append(m)
        coms.append(np.asarray(cm.position_m[link], dtype=float))
        inertias.append(cm.ring_inertia_kg_m2(m))
    return MassModel(
        tuple(names),
        tuple(frames),
        np.array(masses, dtype=float),
        np.array(coms, dtype=float).reshape(-1, 3),
        np.array(inertias, dtype=float).reshape(-1, 3, 3),
    )


@dataclass(frozen=True)
class BodyMotion:
    """Motion of every body's CoM in frame O, batched: arrays ``(..., n_bodies, 3[, 3])``."""

    r: Array
    v: Array
    a: Array
    w: Array
    alpha: Array
    R: Array


def body_motion(
    robot: Robot,
    model: MassModel,
    q: ArrayLike,
    qd: ArrayLike | None = None,
    qdd: ArrayLike | None = None,
) -> BodyMotion:
    """CoM position, velocity, acceleration and body rates for every body of ``model``."""
    frames = frame_motion(robot, q, qd, qdd)
    order = model.frames

    def stack(attr: str) -> Array:
        return np.stack([getattr(frames[f], attr) for f in order], axis=-2)

    R = np.stack([frames[f].R for f in order], axis=-3)
    p, v, w, a, al = stack("p"), stack("v"), stack("w"), stack("a"), stack("alpha")
    c = np.einsum("...bij,bj->...bi", R, model.com_m)
    r = p + c
    vel = v + _cross(w, c)
    acc = a + _cross(al, c) + _cross(w, _cross(w, c))
    return BodyMotion(r=r, v=vel, a=acc, w=w, alpha=al, R=R)
