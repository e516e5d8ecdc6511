"""``forbal robot export-urdf``: our robot model as a URDF for RViz, MuJoCo or the authors' ROS 2
set-up.

The tree and the names are the authors' (forbal_description/urdf/forbal2.xacro, forbal5.xacro):
``world -> base [-> joint0 -> mount] -> joint11 -> link11 -> joint12 -> link12`` and
``... -> joint21 -> link21 -> joint22 -> link22 -> (fixed) ee [-> joint3 -> ee_motor -> joint4 ->
ee_imp]``, ring counter masses as ``<link>_cm`` links, and the loop-closure markers ``lc1`` (end
of link 12) and ``lc2`` (on link 22), which coincide whenever the loop is closed. Every link frame
is the console's frame of the same body (docs/conventions.md), so the exported inertials are the
robot file's numbers in its own frames.

URDF cannot close the loop. ``joint12`` and ``joint22`` are passive revolute joints; a closed
five-bar holds them at ``q12 = q22 = q11 + q21``, a sum of two joints, which URDF's ``<mimic>``
(one joint times a factor plus an offset) cannot express. So whoever publishes joint states sets
them (the authors' controllers publish all joints), and a simulator adds the closure as a
constraint: MuJoCo ``<equality><connect body1="link12" body2="link22" anchor="..."/>``, written in
a comment of the exported file with its numbers (docs/urdf.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yourdfpy
from lxml import etree
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from forbal_core.errors import UrdfError
from forbal_core.frames import frame_motion
from forbal_core.kinematics import joint_positions
from forbal_core.robot import Robot
from forbal_core.urdf.bodies import FRAME_BODY
from forbal_core.urdf.packages import package_name
from forbal_core.urdf.ros2_control import write_ros2_control
from forbal_core.urdf.shape import PASSIVE_JOINTS, TREE, urdf_joint_candidates
from forbal_core.urdf.transforms import rpy_to_matrix, transform

Array = NDArray[np.float64]

#: Console frame -> URDF link name (the authors').
FRAME_LINK = {
    "base": "base",
    "mount": "mount",
    "link11": "link11",
    "link12": "link12",
    "link21": "link21",
    "link22": "link22",
    "ee": "ee",
    "motor": "ee_motor",
    "implement": "ee_imp",
}
_PROBE_RAD = 1e-3
_GREY = yourdfpy.Material(name="grey", color=yourdfpy.Color(rgba=np.array([0.5, 0.5, 0.5, 1.0])))
_STEEL = yourdfpy.Material(
    name="steel", color=yourdfpy.Color(rgba=np.array([0.62, 0.64, 0.68, 1.0]))
)


@dataclass(frozen=True)
class ExportResult:
    """An exported URDF.

    Attributes:
        xml: The URDF text.
        urdf: The yourdfpy model it was written from.
        joint_names: Console joint -> URDF joint.
    """

    xml: str
    urdf: yourdfpy.URDF
    joint_names: dict[str, str]


def _poses(robot: Robot, q: Array) -> dict[str, Array]:
    f = frame_motion(robot, q)
    return {name: transform(m.R, m.p) for name, m in f.items()}


def _inertial(mass: float, com: Array, I: Array) -> yourdfpy.Inertial:
    return yourdfpy.Inertial(origin=transform(np.eye(3), com), mass=float(mass), inertia=I)


def _probe(joint: str) -> dict[str, float]:
    """Console joint values that turn the joint's child by +delta through that joint alone
    (the passive joints follow q11 + q21)."""
    return {"q12": {"q21": _PROBE_RAD}, "q22": {"q11": _PROBE_RAD}}.get(joint, {joint: _PROBE_RAD})


def _q(robot: Robot, values: Mapping[str, float]) -> Array:
    return np.array([values.get(j, 0.0) for j in robot.joint_names], dtype=float)


def _primitive(frame: str, robot: Robot) -> list[yourdfpy.Visual]:
    """Simple shapes where no mesh is named: bars along the links, a pedestal, a small motor."""
    l = robot.geometry.link_length_m
    bars = {"link11": (-l, l), "link21": (-l, l), "link22": (-l, l), "link12": (0.0, l)}
    out: list[yourdfpy.Visual] = []
    if frame in bars:
        a, b = bars[frame]
        origin = transform(Rotation.from_euler("y", np.pi / 2).as_matrix(), [(a + b) / 2, 0, 0])
        geom = yourdfpy.Geometry(cylinder=yourdfpy.Cylinder(radius=0.008, length=b - a))
        out.append(
            yourdfpy.Visual(name=f"{frame}_bar", origin=origin, geometry=geom, material=_GREY)
        )
    elif frame == "base":
        box = yourdfpy.Geometry(box=yourdfpy.Box(size=np.array([0.18, 0.14, 0.012])))
        out.append(
            yourdfpy.Visual(
                name="base_plate",
                origin=transform(np.eye(3), [robot.geometry.base_point_m[0], 0, 0.006]),
                geometry=box,
                material=_GREY,
            )
        )
    elif frame in ("ee", "motor"):
        box = yourdfpy.Geometry(box=yourdfpy.Box(size=np.array([0.03, 0.03, 0.03])))
        out.append(
            yourdfpy.Visual(name=f"{frame}_box", origin=np.eye(4), geometry=box, material=_GREY)
        )
    return out


def _package_uri(path: Path) -> str | None:
    """``package://pkg/rel`` for a file inside a ROS package (a folder with package.xml above
    it), as RViz and robot_state_publisher expect; None outside any package."""
    p = path.resolve()
    for folder in p.parents:
        name = package_name(folder)
        if name is not None:
            return f"package://{name}/{p.relative_to(folder).as_posix()}"
    return None


def _mesh_visuals(robot: Robot, frame: str, mesh_uri: str) -> list[yourdfpy.Visual] | None:
    """The robot file's meshes on ``frame`` (None when the file names no mesh folder)."""
    visual = robot.visual
    if visual is None or not visual.meshes:
        return None
    out = []
    for i, m in enumerate(visual.meshes):
        if m.frame != frame:
            continue
        filename = _package_uri(visual.path(m.file)) if mesh_uri == "package" else None
        filename = filename or visual.uri(m.file, style=mesh_uri)
        geom = yourdfpy.Geometry(
            mesh=yourdfpy.Mesh(filename=filename, scale=np.asarray(m.scale, dtype=float))
        )
        R = rpy_to_matrix(m.rpy_rad)
        out.append(
            yourdfpy.Visual(
                name=f"{frame}_mesh{i}", origin=transform(R, m.xyz_m), geometry=geom, material=_GREY
            )
        )
    return out


def export_urdf(
    robot: Robot,
    *,
    counter_masses: str | dict[str, float] | None = None,
    ros2_control: bool = False,
    mesh_uri: str = "path",
) -> ExportResult:
    """The URDF of ``robot`` (see the module docstring for the tree and the loop closure).

    Args:
        robot: The model.
        counter_masses: Which counter-mass set to write as ``<link>_cm`` links (default: the
            file's default; ``"none"`` writes none).
        ros2_control: Also write the authors' dynamixel ``<ros2_control>`` block (IDs, gains,
            baud) so the file runs on their ROS 2 set-up.
        mesh_uri: How mesh files are named: ``path`` (absolute path), ``file`` (``file://``)
            or ``package`` (``package://pkg/...`` of the ROS package the file sits in, for RViz;
            a path where it sits in none).

    Raises:
        UrdfError: The model cannot be written (e.g. a body on a frame URDF cannot hold).
    """
    variant = robot.variant
    zero = np.zeros(robot.n_joints)
    T0 = _poses(robot, zero)
    names = {j: urdf_joint_candidates(j)[0] for j in TREE[variant]}
    links: dict[str, yourdfpy.Link] = {}
    joints: list[yourdfpy.Joint] = []
    links["world"] = yourdfpy.Link(name="world")
    joints.append(
        yourdfpy.Joint(
            name="origin_to_base", type="fixed", parent="world", child="base", origin=np.eye(4)
        )
    )
    frames = [f for f in FRAME_LINK if f in T0]
    by_frame: dict[str, list[str]] = {f: [] for f in frames}
    for name, body in robot.bodies.items():
        by_frame[body.frame].append(name)
    for frame in frames:
        link = yourdfpy.Link(name=FRAME_LINK[frame])
        own = by_frame[frame]
        main = FRAME_BODY[frame] if FRAME_BODY[frame] in own else (own[0] if own else None)
        if main is None:
            link.inertial = _inertial(0.0, np.zeros(3), np.zeros((3, 3)))
        else:
            b = robot.bodies[main]
            link.inertial = _inertial(b.mass_kg, b.com_in_frame_m, b.inertia_in_frame_kg_m2)
        meshes = _mesh_visuals(robot, frame, mesh_uri)
        link.visuals = meshes if meshes is not None else _primitive(frame, robot)
        links[link.name] = link
        for extra in own:
            if extra == main:
                continue
            b = robot.bodies[extra]
            child = (
                extra
                if extra not in links and extra not in FRAME_LINK.values()
                else f"body_{extra}"
            )
            links[child] = yourdfpy.Link(
                name=child,
                inertial=_inertial(b.mass_kg, b.com_in_frame_m, b.inertia_in_frame_kg_m2),
            )
            joints.append(
                yourdfpy.Joint(
                    name=f"joint_{child}",
                    type="fixed",
                    parent=FRAME_LINK[frame],
                    child=child,
                    origin=np.eye(4),
                )
            )
    friction = robot.friction
    for j, (parent, child) in TREE[variant].items():
        origin = np.linalg.inv(T0[parent]) @ T0[child]
        T1 = _poses(robot, _q(robot, _probe(j)))
        D = T1[child][:3, :3] @ T0[child][:3, :3].T
        axis_world = Rotation.from_matrix(D).as_rotvec() / _PROBE_RAD
        axis = T0[child][:3, :3].T @ axis_world
        axis = axis / np.linalg.norm(axis)
        axis[np.abs(axis) < 1e-9] = 0.0
        lo, hi = robot.joint_limits_rad[j]
        effort = 0.0 if j in PASSIVE_JOINTS else robot.motors[robot.servo(j).model].stall_torque_N_m
        limit = yourdfpy.Limit(
            effort=float(effort),
            velocity=float(robot.velocity_limit_rad_s),
            lower=float(lo),
            upper=float(hi),
        )
        fr = friction.get(j)
        dyn = yourdfpy.Dynamics(damping=fr.viscous_N_m_s, friction=fr.coulomb_N_m) if fr else None
        joints.append(
            yourdfpy.Joint(
                name=names[j],
                type="revolute",
                parent=FRAME_LINK[parent],
                child=FRAME_LINK[child],
                origin=origin,
                axis=axis,
                limit=limit,
                dynamics=dyn,
            )
        )
    joints.append(
        yourdfpy.Joint(
            name="joint_ee",
            type="fixed",
            parent="link22",
            child="ee",
            origin=np.linalg.inv(T0["link22"]) @ T0["ee"],
        )
    )
    # Loop-closure markers: lc1 at the end of link 12, lc2 on link 22, both at p_c.
    for marker, frame in (("lc1", "link12"), ("lc2", "link22")):
        rel = np.linalg.inv(T0[frame]) @ T0["ee"]
        links[marker] = yourdfpy.Link(name=marker)
        joints.append(
            yourdfpy.Joint(
                name=f"joint_{marker}",
                type="fixed",
                parent=FRAME_LINK[frame],
                child=marker,
                origin=transform(np.eye(3), rel[:3, 3]),
            )
        )
    if not robot.is_spatial:
        p_e = joint_positions(robot, zero)["p_e"]
        rel = np.linalg.inv(T0["ee"]) @ np.append(p_e, 1.0)
        links["tool"] = yourdfpy.Link(name="tool")
        joints.append(
            yourdfpy.Joint(
                name="joint_tool",
                type="fixed",
                parent="ee",
                child="tool",
                origin=transform(np.eye(3), rel[:3]),
            )
        )
    _counter_mass_links(robot, counter_masses, links, joints)
    model = yourdfpy.Robot(
        name=robot.name, links=list(links.values()), joints=joints, materials=[_GREY, _STEEL]
    )
    # filename_handler_null: write mesh names as given (the default handler rewrites them).
    urdf = yourdfpy.URDF(
        robot=model,
        build_scene_graph=True,
        load_meshes=False,
        filename_handler=yourdfpy.filename_handler_null,
    )
    root = urdf.write_xml().getroot()
    root.insert(0, etree.Comment(_closure_comment(robot, T0)))
    if ros2_control:
        root.append(write_ros2_control(robot, names, name=f"{robot.name}_ros2_control"))
    xml = etree.tostring(root, pretty_print=True, xml_declaration=True, encoding="utf-8").decode()
    return ExportResult(xml=xml, urdf=urdf, joint_names=names)


def _counter_mass_links(
    robot: Robot,
    config: str | dict[str, float] | None,
    links: dict[str, yourdfpy.Link],
    joints: list[yourdfpy.Joint],
) -> None:
    cm = robot.counter_masses
    for frame, mass in robot.counter_mass_set(config).items():
        if mass <= 0.0:
            continue
        name = f"{FRAME_LINK[frame]}_cm"
        if name in links:
            raise UrdfError(f"link name {name!r} is taken by a body", where=f"bodies.{name}")
        I = cm.ring_inertia_kg_m2(mass)
        visuals = []
        radii = cm.ring_radii_m
        if radii is not None:
            ri, ro = radii
            t = mass / (cm.ring_density_kg_m3 * np.pi * (ro * ro - ri * ri))
            geom = yourdfpy.Geometry(cylinder=yourdfpy.Cylinder(radius=float(ro), length=float(t)))
            R = Rotation.from_euler("x", np.pi / 2).as_matrix()  # cylinder axis z -> ring axis y
            visuals.append(
                yourdfpy.Visual(
                    name=f"{name}_ring",
                    origin=transform(R, np.zeros(3)),
                    geometry=geom,
                    material=_STEEL,
                )
            )
        links[name] = yourdfpy.Link(
            name=name, inertial=_inertial(mass, np.zeros(3), I), visuals=visuals
        )
        joints.append(
            yourdfpy.Joint(
                name=f"joint_{name}",
                type="fixed",
                parent=FRAME_LINK[frame],
                child=name,
                origin=transform(np.eye(3), cm.position_m[frame]),
            )
        )


def _closure_comment(robot: Robot, T0: Mapping[str, Array]) -> str:
    anchor = (np.linalg.inv(T0["link12"]) @ T0["ee"])[:3, 3]
    a = " ".join(f"{v:.6g}" for v in anchor)
    return (
        f" {robot.name}: written by `forbal robot export-urdf` from the Forbal Console robot "
        "model. Frames and units as docs/conventions.md (SI). A closed five-bar is not a tree: "
        "joint12 and joint22 are passive and the loop holds them at q12 = q22 = q11 + q21 "
        "(publish them so in joint_states; URDF's <mimic> cannot take a sum). lc1 (end of link12) "
        "and lc2 (on link22) are the closure point; in MuJoCo close the loop with <equality>"
        f'<connect body1="link12" body2="link22" anchor="{a}"/></equality> (anchor in link12, '
        'compiler fusestatic="false"). '
    )


def write_urdf(result: ExportResult, path: str | Path) -> Path:
    """Write ``result`` to ``path`` (via a temporary file, so a failure leaves nothing)."""
    out = Path(path)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(result.xml, encoding="utf-8")
    tmp.replace(out)
    return out
