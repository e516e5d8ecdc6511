"""``forbal robot import-urdf``: a robot file from a lab's URDF or xacro.

What comes from the URDF: the variant (``joint0`` makes it a Forbal-5), the geometry (link
length, p_b, the link planes' y, the closed-loop point's and the tool's offsets, the mount height,
the joint 3 -> 4 offset), every body's mass, CoM and full inertia tensor, the ring counter masses
(``<link>_cm`` links, as the authors' ``ringmass`` macro makes them), the joint limits, and from a
``<ros2_control>`` block of the dynamixel_hardware plugin the servo IDs, gains and baud rate.
What a URDF does not hold (motor data, friction, the speed limit, the paper's counter-mass sets)
comes from a template robot (the shipped model of the same variant unless told otherwise).

The geometry is read at the URDF's zero configuration; then the console's own kinematics
(:func:`forbal_core.frames.frame_motion`) is run for the new model and must put every link where
yourdfpy's forward kinematics of the URDF does, at several configurations with the loop closed
(``q12 = q22 = q11 + q21``). A URDF that is not a Forbal five-bar of this shape fails that check and
is refused with the name of the first link that is off; nothing is written.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from forbal_core.errors import RobotConfigError, UrdfError
from forbal_core.frames import frame_motion
from forbal_core.robot import JOINTS, Robot, load_robot, robot_from_dict
from forbal_core.urdf.bodies import counter_masses_from, read_bodies
from forbal_core.urdf.ros2_control import Ros2Control, read_ros2_control
from forbal_core.urdf.shape import (
    PASSIVE_JOINTS,
    TREE,
    FiveBarTree,
    find_five_bar,
    joint_xpath,
    link_xpath,
    load_urdf_model,
)
from forbal_core.urdf.source import read_urdf
from forbal_core.urdf.visuals import read_meshes

Array = NDArray[np.float64]

#: Test configurations (fractions of each joint range) for the kinematic cross-check.
_CHECK_FRACTIONS = (0.5, 0.3, 0.7, 0.45)
_POS_TOL_M = 1e-6
_ROT_TOL = 1e-6
_PROBE_RAD = 0.3


@dataclass
class ImportResult:
    """A robot model imported from a URDF.

    Attributes:
        robot: The validated model.
        data: The same as a dict (what the robot file holds).
        comments: Dotted key -> where the value came from (comments in the robot file).
        notes: What the import decided that a reader should know (taken from the template, a
            joint turning the other way, a ros2_control joint it did not know, ...).
        header: The file's opening comment lines.
    """

    robot: Robot
    data: dict[str, Any]
    comments: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    header: list[str] = field(default_factory=list)


def _zero_cfg(tree: FiveBarTree) -> dict[str, float]:
    return dict.fromkeys(tree.joints, 0.0)


def _geometry(tree: FiveBarTree, template: Robot) -> tuple[dict[str, Any], dict[str, str]]:
    """Geometry fields from the URDF at its zero configuration (all joints 0)."""
    cfg = _zero_cfg(tree)
    fl = tree.frame_links

    def p(frame: str) -> Array:
        return tree.link_pose(cfg, fl[frame])[:3, 3]

    spatial = tree.variant == "forbal5"
    mount = p("mount") if spatial else np.zeros(3)
    p11, p21, p12, p22, pee = p("link11"), p("link21"), p("link12"), p("link22"), p("ee")
    l = float(np.linalg.norm((p12 - p11)[[0, 2]]))
    g: dict[str, Any] = dict(template.geometry.model_dump())
    src: dict[str, str] = {}
    g["link_length_m"] = l
    src["geometry.link_length_m"] = f"{joint_xpath(tree.joints['q12'])}/origin"
    g["base_point_m"] = [float(p11[0]), float(p11[2])]
    src["geometry.base_point_m"] = f"{joint_xpath(tree.joints['q11'])}/origin (x, z)"
    g["joint_y_m"] = [float(p11[1] - mount[1]), float(p21[1] - mount[1])]
    src["geometry.joint_y_m"] = (
        f"y of {joint_xpath(tree.joints['q11'])} and {joint_xpath(tree.joints['q21'])}"
    )
    g["ee_y_offset_m"] = float(pee[1] - p22[1])
    src["geometry.ee_y_offset_m"] = f"{link_xpath(fl['ee'])}: y from link 22"
    if spatial:
        g["mount_height_m"] = float(mount[2])
        src["geometry.mount_height_m"] = f"{joint_xpath(tree.joints['q0'])}/origin z"
        pm, pi = p("motor"), p("implement")
        g["tool_extension_m"] = float(pm[0] - pee[0])
        g["tool_y_offset_m"] = float(pm[1] - pee[1])
        src["geometry.tool_extension_m"] = f"{joint_xpath(tree.joints['q3'])}/origin x"
        src["geometry.tool_y_offset_m"] = f"{joint_xpath(tree.joints['q3'])}/origin y"
        # The motor frame is level at q = 0 in the console's model: the offset is in frame O.
        g["implement_offset_m"] = (pi - pm).tolist()
        src["geometry.implement_offset_m"] = (
            f"{joint_xpath(tree.joints['q4'])}/origin, in the level motor frame"
        )
    else:
        tool = next((n for n in ("tool", "tool0") if tree.attached.get(n) == "ee"), None)
        if tool is not None:
            pt = tree.link_pose(cfg, tool)[:3, 3]
            g["tool_extension_m"] = float(pt[0] - pee[0])
            g["tool_y_offset_m"] = float(pt[1] - pee[1])
            src["geometry.tool_extension_m"] = f"{link_xpath(tool)}: x from the ee"
            src["geometry.tool_y_offset_m"] = f"{link_xpath(tool)}: y from the ee"
    return _snap(g), src


#: Geometry read from joint origins is rounded to 0.1 nm: the authors' rpy of 1.57079633 for
#: pi/2 leaves ~6e-11 m of round-off in the joint 3 -> 4 offset.
_GEOMETRY_DECIMALS = 10


def _snap(value: Any) -> Any:
    if isinstance(value, float):
        return round(value, _GEOMETRY_DECIMALS) + 0.0
    if isinstance(value, list):
        return [_snap(v) for v in value]
    if isinstance(value, dict):
        return {k: _snap(v) for k, v in value.items()}
    return value


def _rotation_delta(R1: Array, R0: Array) -> Array:
    return R1 @ R0.T


def _our_q(robot: Robot, values: Mapping[str, float]) -> Array:
    return np.array([values.get(j, 0.0) for j in robot.joint_names], dtype=float)


def _urdf_cfg(
    tree: FiveBarTree, signs: Mapping[str, float], q: Mapping[str, float]
) -> dict[str, float]:
    """URDF joint values for console joint values ``q`` (loop closed)."""
    interior = q.get("q11", 0.0) + q.get("q21", 0.0)
    cfg = {}
    for j in tree.joints:
        value = interior if j in PASSIVE_JOINTS else q.get(j, 0.0)
        cfg[j] = signs.get(j, 1.0) * value
    return cfg


def _joint_signs(tree: FiveBarTree, robot: Robot) -> dict[str, float]:
    """+1 where the URDF joint turns like the console's joint, -1 where it turns the other way.

    Raises:
        UrdfError: A joint that turns about another axis than the console's.
    """
    signs: dict[str, float] = {}
    d = _PROBE_RAD
    order = ("q0", "q11", "q21", "q12", "q22", "q3", "q4")
    for j in (k for k in order if k in tree.joints):
        child = TREE[tree.variant][j][1]
        link = tree.frame_links[child]
        # Console joint values that turn `child` by d through joint j alone.
        probe = {"q12": {"q21": d}, "q22": {"q11": d}}.get(j, {j: d})
        q_ours = _our_q(robot, probe)
        f0 = frame_motion(robot, np.zeros(robot.n_joints))[child].R
        f1 = frame_motion(robot, q_ours)[child].R
        ours = _rotation_delta(f1, f0)
        u0 = tree.link_pose(_urdf_cfg(tree, signs, {}), link)[:3, :3]
        found = None
        for s in (1.0, -1.0):
            trial = dict(signs) | {j: s}
            u1 = tree.link_pose(_urdf_cfg(tree, trial, probe), link)[:3, :3]
            if np.allclose(_rotation_delta(u1, u0), ours, atol=_ROT_TOL):
                found = s
                break
        if found is None:
            name = tree.joints[j]
            axis = tree.urdf.joint_map[name].axis
            raise UrdfError(
                f"{tree.source.path}: {joint_xpath(name)} (axis {np.round(axis, 6).tolist()} in "
                f"{tree.frame_links[TREE[tree.variant][j][0]]!r}) does not turn {link!r} the way "
                f"the Forbal's {j} does (docs/urdf.md, frames)",
                value=np.asarray(axis).tolist(),
                where=f"{joint_xpath(name)}/axis",
            )
        signs[j] = found
    return signs


def _limits(
    tree: FiveBarTree, signs: Mapping[str, float], template: Robot
) -> tuple[dict[str, list[float]], dict[str, str], list[str]]:
    limits: dict[str, list[float]] = {}
    src: dict[str, str] = {}
    notes: list[str] = []
    for j, name in tree.joints.items():
        joint = tree.urdf.joint_map[name]
        lim = joint.limit
        if joint.type == "continuous" or lim is None or lim.lower is None or lim.upper is None:
            limits[j] = list(template.joint_limits_rad[j])
            notes.append(f"{j}: {joint_xpath(name)} has no lower/upper limit: kept the template's")
            continue
        lo, hi = float(lim.lower), float(lim.upper)
        if signs[j] < 0:
            lo, hi = -hi, -lo
            notes.append(
                f"{j}: {joint_xpath(name)} turns opposite to the Forbal's {j}: {j} = -{name}"
            )
        limits[j] = [lo, hi]
        src[f"joint_limits_rad.{j}"] = f"{joint_xpath(name)}/limit"
    return limits, src, notes


def _check_kinematics(
    tree: FiveBarTree, robot: Robot, signs: Mapping[str, float]
) -> dict[str, tuple[Array, Array]]:
    """Cross-check the new model against the URDF; returns each URDF link's constant pose in
    its console frame ``(R, p)``.

    Raises:
        UrdfError: Naming the first link the model puts elsewhere than the URDF does.
    """
    names = robot.joint_names
    lim = robot.q_limits_rad
    lo, hi = robot.interior_limits_rad
    fixed: dict[str, tuple[Array, Array]] = {}
    links = {link: frame for frame, link in tree.frame_links.items()} | tree.attached
    for k, frac in enumerate(_CHECK_FRACTIONS):
        q = lim[:, 0] + frac * (lim[:, 1] - lim[:, 0])
        qd = dict(zip(names, q, strict=True))
        # Keep the rhombus inside its interior-angle limits (a valid closed configuration).
        s = qd["q11"] + qd["q21"]
        target = lo + frac * (hi - lo)
        qd["q11"] += (target - s) / 2.0
        qd["q21"] += (target - s) / 2.0
        f = frame_motion(robot, _our_q(robot, qd))
        cfg = _urdf_cfg(tree, signs, qd)
        for link, frame in links.items():
            T = tree.link_pose(cfg, link)
            Rf, pf = f[frame].R, f[frame].p
            R_rel = Rf.T @ T[:3, :3]
            p_rel = Rf.T @ (T[:3, 3] - pf)
            if k == 0:
                fixed[link] = (R_rel, p_rel)
                if link == tree.frame_links.get(frame) and np.linalg.norm(p_rel) > _POS_TOL_M:
                    raise _off(tree, link, frame, T[:3, 3], pf, qd)
                continue
            R0, p0 = fixed[link]
            if np.linalg.norm(p_rel - p0) > _POS_TOL_M or not np.allclose(R_rel, R0, atol=_ROT_TOL):
                raise _off(tree, link, frame, T[:3, 3], pf + Rf @ p0, qd)
    if "lc1" in tree.closure_links and "lc2" in tree.closure_links:
        for frac in _CHECK_FRACTIONS:
            qd = dict(zip(names, lim[:, 0] + frac * (lim[:, 1] - lim[:, 0]), strict=True))
            cfg = _urdf_cfg(tree, signs, qd)
            a, b = tree.link_pose(cfg, "lc1")[:3, 3], tree.link_pose(cfg, "lc2")[:3, 3]
            if np.linalg.norm((a - b)[[0, 2]]) > _POS_TOL_M:
                raise UrdfError(
                    f"{tree.source.path}: the loop does not close: {link_xpath('lc1')} (end of "
                    f"link 12) at x, z = {np.round(a[[0, 2]], 5).tolist()} m but "
                    f"{link_xpath('lc2')} (on link 22) at {np.round(b[[0, 2]], 5).tolist()} m for "
                    f"q11 = {qd['q11']:.3f}, q21 = {qd['q21']:.3f} rad (the five-bar is a "
                    "parallelogram of four equal links)",
                    value=float(np.linalg.norm((a - b)[[0, 2]])),
                    allowed=(0.0, _POS_TOL_M),
                    where=link_xpath("lc1"),
                )
    return fixed


def _off(
    tree: FiveBarTree, link: str, frame: str, urdf_p: Array, model_p: Array, q: Mapping[str, float]
) -> UrdfError:
    qs = ", ".join(f"{k} = {v:.3f}" for k, v in q.items())
    return UrdfError(
        f"{tree.source.path}: not a Forbal five-bar of the expected shape: at {qs} rad the URDF "
        f"puts {link_xpath(link)} at {np.round(urdf_p, 5).tolist()} m, a five-bar with its "
        f"geometry puts the {frame} frame at {np.round(model_p, 5).tolist()} m (equal links, a "
        "common axis for joints 11 and 21, the ee on link 22 at the closed-loop point; "
        "docs/urdf.md)",
        value=np.round(urdf_p, 6).tolist(),
        allowed=np.round(model_p, 6).tolist(),
        where=link_xpath(link),
    )


def import_urdf(
    path: str | Path,
    *,
    template: str | Path | None = None,
    name: str | None = None,
    package_paths: Sequence[str | Path] = (),
    xacro_args: Mapping[str, str] | None = None,
    counter_mass_set: str = "urdf",
) -> ImportResult:
    """Build a robot model from a URDF or xacro file.

    Args:
        path: The ``.urdf`` / ``.xacro`` file (e.g. the authors' ``forbal5.urdf.xacro``).
        template: Robot (name or file) for what a URDF does not hold; default: the shipped
            model of the detected variant.
        name: The new robot's name (default: the URDF's ``<robot name>``).
        package_paths: Extra folders to find ROS packages in (``$(find)``, ``package://``).
        xacro_args: ``<xacro:arg>`` values.
        counter_mass_set: Name of the counter-mass set read from the ``<link>_cm`` links.

    Raises:
        UrdfError: The file is not a Forbal five-bar of this shape or lacks an element.
        RobotConfigError: The template cannot be loaded, or the result breaks a robot rule.
    """
    source = read_urdf(path, package_paths=package_paths, xacro_args=xacro_args)
    tree = find_five_bar(source, load_urdf_model(source))
    base = load_robot(template if template is not None else tree.variant)
    if base.variant != tree.variant:
        raise RobotConfigError(
            f"template {base.name!r} is a {base.variant}, the URDF a {tree.variant}",
            value=base.variant,
            allowed=tree.variant,
            where="template",
        )
    notes: list[str] = []
    comments: dict[str, str] = {}
    geometry, src = _geometry(tree, base)
    comments.update(src)
    data: dict[str, Any] = base.model_dump(mode="json", exclude_none=True)
    data["name"] = name or str(tree.urdf.robot.name or base.name)
    data["description"] = f"imported from {source.path.name} by forbal robot import-urdf"
    data["geometry"] = geometry
    # Provisional model (template bodies) to learn the joint directions from.
    try:
        probe = robot_from_dict(data, origin=str(source.path))
    except RobotConfigError as exc:
        raise UrdfError(
            f"{source.path}: its geometry is not a Forbal's: {exc.message}", where=exc.where
        ) from exc
    signs = _joint_signs(tree, probe)
    limits, src, lim_notes = _limits(tree, signs, base)
    comments.update(src)
    notes += lim_notes
    data["joint_limits_rad"] = limits
    try:
        shaped = robot_from_dict(data, origin=str(source.path))
    except RobotConfigError as exc:
        raise UrdfError(exc.message, value=exc.value, where=exc.where) from exc
    fixed = _check_kinematics(tree, shaped, signs)
    bodies, cm, body_comments, body_notes = read_bodies(tree, fixed)
    comments.update(body_comments)
    notes += body_notes
    data["bodies"] = bodies
    data["counter_masses"] = counter_masses_from(base, cm, counter_mass_set, tree, comments, notes)
    visual, mesh_notes = read_meshes(tree, fixed)
    notes += mesh_notes
    if visual is not None:
        data["visual"] = visual
        comments["visual.mesh_dir"] = "the folder of the URDF's <visual><mesh> files"
    r2c = read_ros2_control(source.root, joints=JOINTS[tree.variant], path=source.path)
    _apply_ros2_control(data, r2c, comments, notes)
    header = [
        f" {data['name']}: imported from {source.path} by `forbal robot import-urdf`.",
        " From the URDF: geometry, bodies (mass, CoM, inertia tensor), counter-mass rings, joint",
        " limits" + (", servo IDs, gains and baud (its <ros2_control>)." if r2c else "."),
        f" From the template {base.name!r}: motors, friction, speed limit and what else the URDF",
        " lacks. Units SI; frames as docs/conventions.md; each value's source in its comment.",
    ]
    try:
        robot = robot_from_dict(data, origin=str(source.path))
    except RobotConfigError as exc:
        raise UrdfError(exc.message, value=exc.value, where=exc.where) from exc
    return ImportResult(robot=robot, data=data, comments=comments, notes=notes, header=header)


def _apply_ros2_control(
    data: dict[str, Any], r2c: Ros2Control | None, comments: dict[str, str], notes: list[str]
) -> None:
    if r2c is None:
        notes.append(
            "no dynamixel <ros2_control> block: servo IDs, gains and baud from the template"
        )
        return
    notes += r2c.notes
    servos = [dict(s) for s in data["servos"]]
    for i, s in enumerate(servos):
        got = r2c.joints.get(s["joint"])
        if got is None:
            continue
        s.update(got.fields)
        comments[f"servos[{i}]"] = f"<ros2_control> {joint_xpath(got.urdf_name)}"
    data["servos"] = servos
    bus = dict(data.get("bus", {}))
    if r2c.baud is not None:
        bus["baud"] = r2c.baud
        comments["bus.baud"] = "<ros2_control> hardware param baud_rate"
    if r2c.port is not None:
        bus["port"] = r2c.port
        comments["bus.port"] = "<ros2_control> hardware param usb_port"
    data["bus"] = bus
