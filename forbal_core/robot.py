"""Robot models: Forbal-2 and Forbal-5 as validated data loaded from TOML files.

Everything physical about an arm (geometry, Table I bodies, Table III counter masses, Table IV
limits, Table V servo gains, motor data, friction) lives in a TOML file; this module only loads
and validates it. Users change a payload or the counter masses by editing a copy of the file and
passing its path to :func:`load_robot`.

Conventions (see ``docs/conventions.md``):

* Base/sensor frame O: x towards the workspace, z up (gravity along -z), y = z x x, which is the
  axis of every five-bar joint.
* Link frames: origin at the proximal joint, x along the link towards its distal joint, y along
  the joint axis (the five-bar plane normal), z = x x y (in the plane). Table I CoMs are given in
  these frames.
* Absolute link angles ``a`` are measured in the x-z plane from +x towards +z. The paper's joint
  convention has ``a21 = q21`` and ``a11 = -q11``; the rhombus interior angle is ``q11 + q21``.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from forbal_core.errors import RobotConfigError
from forbal_core.robot_visual import Visual

Variant = Literal["forbal2", "forbal5"]
CounterMassConfig = Literal["none", "theoretical", "actual"]

JOINTS: dict[str, tuple[str, ...]] = {
    "forbal2": ("q11", "q21"),
    "forbal5": ("q0", "q11", "q21", "q3", "q4"),
}
POSE_AXES: dict[str, tuple[str, ...]] = {
    "forbal2": ("x", "z"),
    "forbal5": ("x", "y", "z", "pitch", "yaw"),
}
#: Frames a body may be attached to, per variant.
FRAMES: dict[str, tuple[str, ...]] = {
    "forbal2": ("base", "link11", "link12", "link21", "link22", "ee"),
    "forbal5": (
        "base",
        "mount",
        "link11",
        "link12",
        "link21",
        "link22",
        "ee",
        "motor",
        "implement",
    ),
}
COUNTER_MASS_LINKS = ("link11", "link21", "link22")

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Range = Annotated[list[float], Field(min_length=2, max_length=2)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Geometry(_Model):
    """Lengths in metres. The five-bar's joints share one axis direction (y) but not one plane:
    links 11/12 and 21/22 move in planes ``y = joint_y_m[0]`` and ``joint_y_m[1]``, the
    closed-loop point p_c and the tool sit in further planes. Motion is planar in every plane, so
    the planar closed form stays exact for x and z; the y offsets move bodies (moment Mx) and, on
    Forbal-5, the implement point sideways off the mount's radial plane.

    Attributes:
        link_length_m: l, the length of all four links between joints (paper: 0.200 m).
        tool_extension_m: l_e, distance from the closed-loop point p_c to the end effector p_e
            along link 22 (Forbal-2: the tool point; Forbal-5: joint 3).
        base_point_m: p_b = (x, z) of the axis of joints 11 and 21 in frame O (Forbal-5: with
            the mount at q0 = 0, including ``mount_height_m``).
        joint_y_m: y of joints 11 and 21 (the planes of links 11/12 and of links 21/22) in the
            mount frame (Forbal-2: frame O).
        ee_y_offset_m: y of p_c (origin of the ``ee`` frame) from the plane of link 22.
        tool_y_offset_m: y of p_e (Forbal-2 tool point; Forbal-5 joint 3) from the ``ee`` frame.
        implement_offset_m: Forbal-5 only: vector from joint 3 to joint 4 (the implement point
            the pose refers to) in the EE-motor frame, ``_M p_me`` of the paper.
        mount_height_m: Forbal-5 only: height of joint 0's frame (the ``mount`` frame origin)
            above O; bodies on the mount are given from there.
    """

    link_length_m: float = Field(gt=0.0, le=2.0)
    tool_extension_m: float = Field(ge=0.0, le=1.0)
    base_point_m: Range
    joint_y_m: Range = Field(default_factory=lambda: [0.0, 0.0])
    ee_y_offset_m: float = Field(default=0.0, ge=-1.0, le=1.0)
    tool_y_offset_m: float = Field(default=0.0, ge=-1.0, le=1.0)
    implement_offset_m: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    mount_height_m: float = Field(default=0.0, ge=0.0, le=2.0)

    @property
    def closed_loop_y_m(self) -> float:
        """y of p_c (the ``ee`` frame origin) in the mount frame, m."""
        return self.joint_y_m[1] + self.ee_y_offset_m

    @property
    def tool_y_m(self) -> float:
        """y of p_e (Forbal-2 tool point, Forbal-5 joint 3) in the mount frame, m."""
        return self.closed_loop_y_m + self.tool_y_offset_m

    @property
    def implement_y_m(self) -> float:
        """Forbal-5: y of joint 4 (the implement point) in the mount frame, m (pitch-free)."""
        return self.tool_y_m + self.implement_offset_m[1]


#: Round-off allowed in the physical checks of an inertia tensor, kg m^2.
_INERTIA_TOL = 1e-12


class Inertia(_Model):
    """Inertia tensor about the CoM, kg m^2, with URDF's names: ``ixy`` is the tensor entry
    ``I[0, 1] = -sum(m x y)``. A list ``[Ixx, Iyy, Izz]`` is accepted for a diagonal tensor."""

    ixx: float = 0.0
    iyy: float = 0.0
    izz: float = 0.0
    ixy: float = 0.0
    ixz: float = 0.0
    iyz: float = 0.0

    @model_validator(mode="before")
    @classmethod
    def _from_list(cls, data: Any) -> Any:
        if isinstance(data, (list, tuple)):
            if len(data) != 3:
                raise ValueError(
                    f"inertia as a list must be the 3 diagonal moments [Ixx, Iyy, Izz], got "
                    f"{len(data)} values (use a table ixx, iyy, izz, ixy, ixz, iyz for a tensor)"
                )
            return {"ixx": data[0], "iyy": data[1], "izz": data[2]}
        return data

    @model_validator(mode="after")
    def _physical(self) -> Inertia:
        eig = np.linalg.eigvalsh(self.tensor)
        if eig[0] < -_INERTIA_TOL:
            raise ValueError(
                f"inertia tensor is not positive semi-definite (eigenvalues {eig.tolist()} kg m^2)"
            )
        if eig[0] + eig[1] < eig[2] - _INERTIA_TOL:
            raise ValueError(
                f"principal inertias {eig.tolist()} kg m^2 break the triangle inequality "
                "I1 + I2 >= I3 of a real body"
            )
        return self

    @property
    def tensor(self) -> NDArray[np.float64]:
        """The symmetric ``(3, 3)`` tensor, kg m^2."""
        return np.array(
            [
                [self.ixx, self.ixy, self.ixz],
                [self.ixy, self.iyy, self.iyz],
                [self.ixz, self.iyz, self.izz],
            ]
        )

    @property
    def diagonal(self) -> list[float]:
        """``[Ixx, Iyy, Izz]``, kg m^2."""
        return [self.ixx, self.iyy, self.izz]

    def scaled(self, factor: float) -> Inertia:
        """This tensor times ``factor`` (a body of the same shape and another mass)."""
        return Inertia(**{k: v * factor for k, v in self.model_dump().items()})


def rpy_matrix(rpy_rad: ArrayLike) -> NDArray[np.float64]:
    """URDF roll-pitch-yaw ``(3,)`` rad as a rotation matrix ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = (float(v) for v in np.asarray(rpy_rad, dtype=float))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


class Body(_Model):
    """A rigid body of Table I.

    Attributes:
        frame: The frame it moves with (see :data:`FRAMES`).
        mass_kg: Mass.
        com_m: Centre of mass, metres, in the data frame (below).
        inertia_kg_m2: Inertia tensor about the CoM in the data frame (:class:`Inertia`; a list
            of three is a diagonal tensor).
        rpy_rad: Orientation of the data frame in ``frame`` as URDF roll-pitch-yaw, rad: lets a
            file carry CAD values written in a frame that differs from ours (e.g. the authors'
            ``ee_motor`` frame) unchanged. Default: the data frame is ``frame``.
    """

    frame: str
    mass_kg: float = Field(ge=0.0, le=50.0)
    com_m: Vec3
    inertia_kg_m2: Inertia = Field(default_factory=Inertia)
    rpy_rad: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])

    @property
    def com_in_frame_m(self) -> NDArray[np.float64]:
        """CoM ``(3,)`` in ``frame``, m."""
        return rpy_matrix(self.rpy_rad) @ np.asarray(self.com_m, dtype=float)

    @property
    def inertia_in_frame_kg_m2(self) -> NDArray[np.float64]:
        """Inertia tensor ``(3, 3)`` about the CoM along the axes of ``frame``, kg m^2."""
        R = rpy_matrix(self.rpy_rad)
        return R @ self.inertia_kg_m2.tensor @ R.T


class CounterMasses(_Model):
    """Counter masses on links 11, 21 and 22 (paper: rings on a shaft l behind the joint).

    Attributes:
        position_m: Where each counter mass sits in its link frame, metres.
        ring_inertia_kg_m2_per_kg: Principal inertia per kg of counter mass along the link-frame
            axes, used when no ring geometry is given.
        ring_radii_m: ``[inner, outer]`` radius of a solid steel ring stack with its axis along
            y; with ``ring_density_kg_m3`` its thickness follows from the mass and its inertia is
            that of a hollow cylinder (the authors' ``ringmass`` macro).
        ring_density_kg_m3: Density of the rings (steel: 8050).
        sets: Named sets in kg per link, e.g. ``theoretical`` and ``actual`` from Table III.
        default: The set used when nothing else is chosen.
        rings_kg: The masses of the available steel rings (paper: 13.2 g and 11.4 g).
    """

    position_m: dict[str, Vec3]
    ring_inertia_kg_m2_per_kg: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    ring_radii_m: Range | None = None
    ring_density_kg_m3: float = Field(default=8050.0, gt=0.0)
    sets: dict[str, dict[str, float]]
    default: str = "theoretical"
    rings_kg: list[float] = Field(default_factory=lambda: [0.0132, 0.0114])

    def ring_inertia_kg_m2(self, mass_kg: float) -> NDArray[np.float64]:
        """Inertia tensor ``(3, 3)`` of a counter mass of ``mass_kg`` about its centre, kg m^2."""
        if self.ring_radii_m is None:
            return np.diag(np.asarray(self.ring_inertia_kg_m2_per_kg, dtype=float) * mass_kg)
        ri, ro = self.ring_radii_m
        area = np.pi * (ro * ro - ri * ri)
        t = mass_kg / (self.ring_density_kg_m3 * area)
        perp = mass_kg * (3.0 * (ro * ro + ri * ri) + t * t) / 12.0
        axial = mass_kg * (ro * ro + ri * ri) / 2.0
        return np.diag([perp, axial, perp])

    @model_validator(mode="after")
    def _check(self) -> CounterMasses:
        if self.ring_radii_m is not None and not 0.0 <= self.ring_radii_m[0] < self.ring_radii_m[1]:
            raise ValueError(
                f"counter_masses.ring_radii_m = {self.ring_radii_m}: need 0 <= inner < outer"
            )
        for link in self.position_m:
            if link not in COUNTER_MASS_LINKS:
                raise ValueError(
                    f"counter_masses.position_m.{link}: unknown link, allowed {COUNTER_MASS_LINKS}"
                )
        for name, values in self.sets.items():
            for link, mass in values.items():
                if link not in self.position_m:
                    raise ValueError(
                        f"counter_masses.sets.{name}.{link}: no position_m for this link"
                    )
                if not 0.0 <= mass <= 20.0:
                    raise ValueError(
                        f"counter_masses.sets.{name}.{link} = {mass} kg: must be in [0, 20]"
                    )
        if self.default not in ("none", *self.sets):
            raise ValueError(f"counter_masses.default = {self.default!r}: not a set name")
        return self


class MotorModel(_Model):
    """Data of one Dynamixel model (ROBOTIS e-Manual, at the supply voltage)."""

    model_number: int = Field(ge=0, le=65535)
    stall_torque_N_m: float = Field(gt=0.0)
    stall_current_A: float = Field(gt=0.0)
    no_load_speed_rad_s: float = Field(gt=0.0)
    gear_ratio: float = Field(gt=0.0)
    torque_sensing: Literal["load", "current"]
    #: Torque from current (XM only): tau = torque_per_amp * I + offset (sign-symmetric).
    torque_per_amp_N_m_A: float = 0.0
    torque_offset_N_m: float = 0.0
    current_unit_A: float = 0.00269
    rotor_inertia_kg_m2: float = Field(default=0.0, ge=0.0)


class Servo(_Model):
    """The servo driving one actuated joint (position gains in register units).

    Gains are stored as the authors' code sets them (Forbal-2 q21 has D = 18000, above the
    X-series register range 0-16383); the Dynamixel driver clamps to the model range and says so.

    The joint angle is ``q = direction * (ticks - 2048) * 2*pi/4096 / gear + zero_offset_rad``.
    """

    joint: str
    id: int = Field(ge=0, le=252)
    model: str
    direction: Literal[-1, 1] = 1
    zero_offset_rad: float = 0.0
    gear: float = Field(default=1.0, gt=0.0)
    position_p_gain: int = Field(ge=0, le=65535)
    position_i_gain: int = Field(default=0, ge=0, le=65535)
    position_d_gain: int = Field(ge=0, le=65535)
    #: Velocity-loop gains (unused in position mode); None leaves the servo's own value.
    velocity_p_gain: int | None = Field(default=None, ge=0, le=65535)
    velocity_i_gain: int | None = Field(default=None, ge=0, le=65535)


class Bus(_Model):
    """The Dynamixel bus the servos were set up on.

    Attributes:
        baud: Bits per second the servos' Baud Rate registers hold (drivers and the emulator
            default to it).
        port: The serial device the lab used (a hint; the console's ``--port`` decides).
    """

    baud: int = Field(default=1_000_000, gt=0, le=10_500_000)
    port: str | None = None


class Friction(_Model):
    """Joint friction: tau_f = coulomb * sign(qd) + viscous * qd (N*m, N*m*s/rad)."""

    coulomb_N_m: float = Field(default=0.0, ge=0.0)
    viscous_N_m_s: float = Field(default=0.0, ge=0.0)


class Robot(_Model):
    """A validated Forbal robot model. Load with :func:`load_robot`.

    Attributes:
        name: Identifier (``forbal2``, ``forbal5`` or a user's name).
        variant: Kinematic variant; decides joints, pose axes and frames.
        gravity_m_s2: Magnitude of gravity (acts along -z of frame O).
        geometry: Link length, tool extension, p_b, implement offset.
        joint_limits_rad: Actuated and passive joint limits ``[min, max]`` (Table IV).
        velocity_limit_rad_s: Joint speed limit (paper: 7 rad/s).
        bodies: Table I bodies by name.
        counter_masses: Counter-mass positions and named sets (Table III).
        motors: Motor data by model name.
        servos: One servo per actuated joint.
        bus: Baud rate (and port hint) of the servo bus.
        friction: Per actuated joint friction.
        visual: The mesh folder and which mesh goes on which frame (None: primitives).
    """

    name: str
    variant: Variant
    description: str = ""
    gravity_m_s2: float = Field(default=9.81, gt=0.0)
    geometry: Geometry
    joint_limits_rad: dict[str, Range]
    velocity_limit_rad_s: float = Field(gt=0.0)
    bodies: dict[str, Body]
    counter_masses: CounterMasses
    motors: dict[str, MotorModel]
    servos: list[Servo]
    bus: Bus = Field(default_factory=Bus)
    friction: dict[str, Friction] = Field(default_factory=dict)
    #: Meshes to draw the arm with (forbal_core/robot_visual.py); None: primitives.
    visual: Visual | None = None

    @model_validator(mode="after")
    def _check(self) -> Robot:
        joints = JOINTS[self.variant]
        needed = (*joints, "q12", "q22")
        for j in needed:
            if j not in self.joint_limits_rad:
                raise ValueError(f"joint_limits_rad.{j}: missing (needed: {list(needed)})")
        for j, (lo, hi) in self.joint_limits_rad.items():
            if j not in needed:
                raise ValueError(f"joint_limits_rad.{j}: unknown joint, allowed {list(needed)}")
            if not lo < hi:
                raise ValueError(f"joint_limits_rad.{j} = [{lo}, {hi}]: min must be < max")
        frames = FRAMES[self.variant]
        for i, mesh in enumerate(self.visual.meshes if self.visual else []):
            if mesh.frame not in frames:
                raise ValueError(
                    f"visual.meshes[{i}].frame = {mesh.frame!r}: unknown frame, allowed "
                    f"{list(frames)}"
                )
        for name, body in self.bodies.items():
            if body.frame not in frames:
                raise ValueError(
                    f"bodies.{name}.frame = {body.frame!r}: unknown frame, allowed {list(frames)}"
                )
        seen: set[str] = set()
        ids: set[int] = set()
        for s in self.servos:
            if s.joint not in joints:
                raise ValueError(f"servos: joint {s.joint!r} is not one of {list(joints)}")
            if s.joint in seen:
                raise ValueError(f"servos: joint {s.joint!r} has two servos")
            if s.id in ids:
                raise ValueError(f"servos: ID {s.id} is used twice")
            if s.model not in self.motors:
                raise ValueError(f"servos.{s.joint}.model = {s.model!r}: not in motors")
            seen.add(s.joint)
            ids.add(s.id)
        if seen != set(joints):
            raise ValueError(f"servos: missing servo for {sorted(set(joints) - seen)}")
        for j in self.friction:
            if j not in joints:
                raise ValueError(f"friction.{j}: unknown joint, allowed {list(joints)}")
        g = self.geometry
        if self.variant == "forbal5":
            if not any(g.implement_offset_m):
                raise ValueError("geometry.implement_offset_m: must be non-zero for forbal5")
            if g.base_point_m[1] < g.mount_height_m:
                raise ValueError(
                    f"geometry.base_point_m z = {g.base_point_m[1]} m: below the mount frame "
                    f"(mount_height_m = {g.mount_height_m} m)"
                )
        else:
            if any(g.implement_offset_m):
                raise ValueError("geometry.implement_offset_m: forbal2 has no implement")
            if g.mount_height_m != 0.0:
                raise ValueError("geometry.mount_height_m: forbal2 has no mount (must be 0)")
        return self

    # ----------------------------------------------------------------------------- derived data
    @property
    def joint_names(self) -> tuple[str, ...]:
        """Actuated joints in the paper's order (``q11, q21`` or ``q0, q11, q21, q3, q4``)."""
        return JOINTS[self.variant]

    @property
    def pose_axes(self) -> tuple[str, ...]:
        """Pose components (``x, z`` or ``x, y, z, pitch, yaw``), metres and radians."""
        return POSE_AXES[self.variant]

    @property
    def n_joints(self) -> int:
        """Number of actuated joints."""
        return len(self.joint_names)

    @property
    def is_spatial(self) -> bool:
        """True for Forbal-5."""
        return self.variant == "forbal5"

    @property
    def q_limits_rad(self) -> NDArray[np.float64]:
        """Actuated joint limits, shape ``(n_joints, 2)`` [min, max], rad."""
        return np.array([self.joint_limits_rad[j] for j in self.joint_names], dtype=float)

    @property
    def interior_limits_rad(self) -> tuple[float, float]:
        """Limits of the rhombus interior angle q12 = q22 = q11 + q21 (both limits applied)."""
        lo = max(self.joint_limits_rad["q12"][0], self.joint_limits_rad["q22"][0])
        hi = min(self.joint_limits_rad["q12"][1], self.joint_limits_rad["q22"][1])
        return lo, hi

    def servo(self, joint: str) -> Servo:
        """The servo of ``joint``."""
        for s in self.servos:
            if s.joint == joint:
                return s
        raise RobotConfigError(
            f"no servo for joint {joint!r}", value=joint, allowed=self.joint_names
        )

    def counter_mass_set(self, config: str | dict[str, float] | None = None) -> dict[str, float]:
        """Counter masses in kg per link for a configuration.

        Args:
            config: ``"none"`` (unbalanced), a set name of the file (``"theoretical"``,
                ``"actual"``, ...), an explicit ``{link: kg}`` mapping, or None for the default.

        Raises:
            RobotConfigError: Unknown set name or link.
        """
        if config is None:
            config = self.counter_masses.default
        if isinstance(config, dict):
            for link, mass in config.items():
                if link not in self.counter_masses.position_m:
                    raise RobotConfigError(
                        f"counter mass for {link!r}: no such counter-mass link",
                        value=link,
                        allowed=list(self.counter_masses.position_m),
                    )
                if not np.isfinite(mass) or not 0.0 <= mass <= 20.0:
                    raise RobotConfigError(
                        f"counter mass {link} = {mass} kg: must be in [0, 20]",
                        value=mass,
                        allowed=(0.0, 20.0),
                        where=link,
                    )
            return {link: float(config.get(link, 0.0)) for link in self.counter_masses.position_m}
        if config == "none":
            return {link: 0.0 for link in self.counter_masses.position_m}
        if config not in self.counter_masses.sets:
            raise RobotConfigError(
                f"unknown counter-mass configuration {config!r}",
                value=config,
                allowed=["none", *self.counter_masses.sets],
            )
        values = self.counter_masses.sets[config]
        return {link: float(values.get(link, 0.0)) for link in self.counter_masses.position_m}

    def with_counter_masses(self, name: str, masses_kg: dict[str, float]) -> Robot:
        """A copy of this robot with an extra named counter-mass set that becomes the default."""
        self.counter_mass_set(masses_kg)  # validates
        sets = dict(self.counter_masses.sets)
        sets[name] = dict(masses_kg)
        cm = self.counter_masses.model_copy(update={"sets": sets, "default": name})
        return self.model_copy(update={"counter_masses": cm})

    def with_body(self, name: str, body: Body) -> Robot:
        """A copy of this robot with ``bodies[name]`` replaced or added (e.g. a new payload)."""
        if body.frame not in FRAMES[self.variant]:
            raise RobotConfigError(
                f"bodies.{name}.frame = {body.frame!r}: unknown frame",
                value=body.frame,
                allowed=list(FRAMES[self.variant]),
            )
        bodies = dict(self.bodies)
        bodies[name] = body
        return self.model_copy(update={"bodies": bodies})


BUILTIN_ROBOTS = ("forbal2", "forbal5")


def load_robot(source: str | Path) -> Robot:
    """Load and validate a robot model.

    Args:
        source: ``"forbal2"`` or ``"forbal5"`` for a shipped model, or a path to a TOML file.

    Returns:
        The validated :class:`Robot`.

    Raises:
        RobotConfigError: The file is missing, is not TOML, or breaks a rule; the message names
            the key and the rule.
    """
    if isinstance(source, str) and source in BUILTIN_ROBOTS:
        text = resources.files("forbal_core").joinpath(f"robots/{source}.toml").read_text("utf-8")
        origin = f"<builtin {source}>"
    else:
        path = Path(source)
        if not path.is_file():
            raise RobotConfigError(
                f"robot file {str(path)!r} not found (builtin names: {list(BUILTIN_ROBOTS)})",
                value=str(path),
                allowed=list(BUILTIN_ROBOTS),
            )
        text = path.read_text("utf-8")
        origin = str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotConfigError(f"{origin}: not valid TOML: {exc}", where=origin) from exc
    robot = robot_from_dict(data, origin=origin)
    if robot.visual is not None and not origin.startswith("<builtin"):
        # A relative mesh folder is relative to the robot file, not to the working directory.
        robot = robot.model_copy(update={"visual": robot.visual.resolved(Path(origin).parent)})
    return robot


def robot_from_dict(data: dict[str, Any], *, origin: str = "<dict>") -> Robot:
    """Validate a robot model given as a dict (the parsed TOML).

    Raises:
        RobotConfigError: Naming the first offending key and the rule.
    """
    try:
        return Robot.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"]) or "<root>"
        msg = err["msg"].removeprefix("Value error, ")
        raise RobotConfigError(
            f"{origin}: {key}: {msg}", value=err.get("input"), where=key
        ) from exc
