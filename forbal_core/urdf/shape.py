"""Recognising a Forbal five-bar in a URDF tree (the shape of the authors' forbal2/5.xacro).

URDF describes trees, so the authors cut the loop open: ``base -> joint11 -> link11 -> joint12 ->
link12`` ends free, ``base -> joint21 -> link21 -> joint22 -> link22 -> (fixed) ee`` carries the
tool, and two massless markers (``lc1`` at the end of link 12, ``lc2`` on link 22) show where the
loop closes; ``joint12`` and ``joint22`` are the passive joints, which a closed loop holds at
``q12 = q22 = q11 + q21``. Forbal-5 puts ``joint0`` (base -> mount) under the five-bar and
``joint3`` (ee -> ee_motor) and ``joint4`` (ee_motor -> ee_imp) after it.

This module finds those joints and links by name (``joint11``, ``q11`` or ``joint_11``), checks
the tree has no other moving joint, and gives the pose of every link for a configuration with
yourdfpy's forward kinematics. Whether the geometry really closes is checked where the robot
model is built (:mod:`forbal_core.urdf.importer`), against the console's own kinematics.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import yourdfpy
from lxml import etree
from numpy.typing import NDArray

from forbal_core.errors import UrdfError
from forbal_core.robot import Variant
from forbal_core.urdf.source import UrdfSource

Array = NDArray[np.float64]

#: URDF joint -> (parent frame, child frame) in the console's frame names, per variant.
TREE: dict[str, dict[str, tuple[str, str]]] = {
    "forbal2": {
        "q11": ("base", "link11"),
        "q12": ("link11", "link12"),
        "q21": ("base", "link21"),
        "q22": ("link21", "link22"),
    },
    "forbal5": {
        "q0": ("base", "mount"),
        "q11": ("mount", "link11"),
        "q12": ("link11", "link12"),
        "q21": ("mount", "link21"),
        "q22": ("link21", "link22"),
        "q3": ("ee", "motor"),
        "q4": ("motor", "implement"),
    },
}
PASSIVE_JOINTS = ("q12", "q22")
MOVING_TYPES = ("revolute", "continuous")


def urdf_joint_candidates(joint: str) -> tuple[str, ...]:
    """Names a URDF may give the console's joint ``joint`` (``q11`` -> joint11, q11, joint_11)."""
    digits = joint[1:]
    return (f"joint{digits}", joint, f"joint_{digits}")


def link_xpath(name: str) -> str:
    """How messages name a link: ``link[name=link11]``."""
    return f"link[name={name}]"


def joint_xpath(name: str) -> str:
    """How messages name a joint: ``joint[name=joint11]``."""
    return f"joint[name={name}]"


@dataclass(frozen=True)
class FiveBarTree:
    """The five-bar found in a URDF.

    Attributes:
        urdf: The yourdfpy model (scene graph built, meshes not loaded).
        source: Where it came from (raw XML for elements yourdfpy drops, e.g. ros2_control).
        variant: ``forbal2`` or ``forbal5``.
        joints: Console joint name -> URDF joint name (``q12``/``q22`` included).
        frame_links: Console frame -> URDF link (``base``, ``link11``, ..., ``ee``, ``motor``...).
        attached: Every other link -> the console frame it is rigidly fixed to.
        closure_links: The loop-closure markers (``lc1`` on link 12, ``lc2`` on link 22), if any.
    """

    urdf: yourdfpy.URDF
    source: UrdfSource
    variant: Variant
    joints: dict[str, str]
    frame_links: dict[str, str]
    attached: dict[str, str] = field(default_factory=dict)
    closure_links: dict[str, str] = field(default_factory=dict)

    def link_pose(self, cfg: Mapping[str, float], link: str) -> Array:
        """Pose ``(4, 4)`` of URDF ``link`` in the base link's frame (frame O) for console
        joint values ``cfg`` (every moving joint, ``q12``/``q22`` included), m and rad."""
        self.urdf.update_cfg({self.joints[j]: float(v) for j, v in cfg.items()})
        base = self.frame_links["base"]
        return np.asarray(self.urdf.get_transform(frame_to=link, frame_from=base), dtype=float)


def load_urdf_model(source: UrdfSource) -> yourdfpy.URDF:
    """Parse ``source`` with yourdfpy (kinematics only; meshes are not loaded).

    Raises:
        UrdfError: A joint names a missing link, a link has two parents, or yourdfpy refuses it.
    """
    root = source.root
    links = {el.get("name") for el in root.findall("link")}
    children: dict[str, str] = {}
    for el in root.findall("joint"):
        name = el.get("name") or "?"
        for tag in ("parent", "child"):
            ref = el.find(tag)
            target = None if ref is None else ref.get("link")
            if target is None:
                raise UrdfError(
                    f"{source.path}: {joint_xpath(name)} has no <{tag} link=...>",
                    where=f"{joint_xpath(name)}/{tag}",
                )
            if target not in links:
                raise UrdfError(
                    f"{source.path}: {joint_xpath(name)}: {tag} link {target!r} is not defined",
                    value=target,
                    where=f"{joint_xpath(name)}/{tag}",
                )
        child = el.find("child").get("link")
        if child in children:
            raise UrdfError(
                f"{source.path}: link {child!r} is the child of both {children[child]!r} and "
                f"{name!r}: a URDF is a tree (a closed loop is cut open, see docs/urdf.md)",
                value=child,
                where=link_xpath(str(child)),
            )
        children[str(child)] = name
    # yourdfpy logs (and then ignores) unsupported bits; keep the CLI quiet.
    logging.getLogger("yourdfpy").setLevel(logging.ERROR)
    try:
        return yourdfpy.URDF.load(
            io.BytesIO(etree.tostring(root)),
            build_scene_graph=True,
            load_meshes=False,
        )
    except Exception as exc:  # yourdfpy raises ValueError, KeyError, URDFError, ...
        raise UrdfError(f"{source.path}: yourdfpy cannot read it: {exc}") from exc


def _find_joint(urdf: yourdfpy.URDF, joint: str) -> yourdfpy.Joint | None:
    for candidate in urdf_joint_candidates(joint):
        if candidate in urdf.joint_map:
            j: yourdfpy.Joint = urdf.joint_map[candidate]
            return j
    return None


def _fixed_frame_of(
    urdf: yourdfpy.URDF, link: str, frames_by_link: Mapping[str, str]
) -> tuple[str | None, str | None]:
    """(console frame, first non-fixed joint) above ``link`` through fixed joints only."""
    parent_joint = {j.child: j for j in urdf.robot.joints}
    current = link
    while current not in frames_by_link:
        j = parent_joint.get(current)
        if j is None:
            return None, None  # reached a root (e.g. "world") without meeting a frame
        if j.type != "fixed":
            return None, j.name
        current = j.parent
    return frames_by_link[current], None


def find_five_bar(source: UrdfSource, urdf: yourdfpy.URDF) -> FiveBarTree:
    """Identify the Forbal joints and frames in ``urdf``.

    Raises:
        UrdfError: A five-bar joint is missing, has the wrong type, parent or child, or another
            moving joint exists; the message names the element.
    """
    path = source.path
    variant: Variant = "forbal5" if _find_joint(urdf, "q0") is not None else "forbal2"
    joints: dict[str, str] = {}
    frame_links: dict[str, str] = {}
    tree = TREE[variant]
    for q, (parent_frame, child_frame) in tree.items():
        j = _find_joint(urdf, q)
        if j is None:
            names = " or ".join(urdf_joint_candidates(q))
            raise UrdfError(
                f"{path}: no joint {names}: a {variant} five-bar needs "
                f"{', '.join(urdf_joint_candidates(k)[0] for k in tree)} (docs/urdf.md)",
                value=q,
                allowed=[urdf_joint_candidates(k)[0] for k in tree],
                where=joint_xpath(urdf_joint_candidates(q)[0]),
            )
        if j.type not in MOVING_TYPES:
            raise UrdfError(
                f"{path}: {joint_xpath(j.name)} is {j.type!r}: the five-bar's joints turn "
                f"(allowed {list(MOVING_TYPES)})",
                value=j.type,
                allowed=list(MOVING_TYPES),
                where=joint_xpath(j.name),
            )
        joints[q] = j.name
        if parent_frame in frame_links and frame_links[parent_frame] != j.parent:
            raise UrdfError(
                f"{path}: {joint_xpath(j.name)}: parent is {j.parent!r}, expected "
                f"{frame_links[parent_frame]!r} (the {parent_frame} link)",
                value=j.parent,
                allowed=frame_links[parent_frame],
                where=f"{joint_xpath(j.name)}/parent",
            )
        frame_links.setdefault(parent_frame, j.parent)
        if child_frame in frame_links and frame_links[child_frame] != j.child:
            raise UrdfError(
                f"{path}: {joint_xpath(j.name)}: child is {j.child!r}, expected "
                f"{frame_links[child_frame]!r}",
                value=j.child,
                where=f"{joint_xpath(j.name)}/child",
            )
        frame_links[child_frame] = j.child
    # The ee frame: on Forbal-5 the parent of joint 3; on Forbal-2 a link fixed to link 22
    # named "ee" (the authors' name) or "tool".
    if variant == "forbal2":
        ee = next((n for n in ("ee", "tool", "ee_link") if n in urdf.link_map), None)
        if ee is None:
            raise UrdfError(
                f"{path}: no link 'ee' (the end-effector, fixed to link 22 at the closed-loop "
                "point, as in the authors' forbal2.xacro)",
                where=link_xpath("ee"),
            )
        frame_links["ee"] = ee
    moving_links = dict.fromkeys(frame_links.values())
    ee_frame, via = _fixed_frame_of(urdf, frame_links["ee"], {frame_links["link22"]: "link22"})
    if ee_frame != "link22":
        raise UrdfError(
            f"{path}: {link_xpath(frame_links['ee'])} must be fixed to "
            f"{frame_links['link22']!r} (link 22) by fixed joints"
            + (f"; {joint_xpath(via)} moves" if via else ""),
            where=link_xpath(frame_links["ee"]),
        )
    # Every other moving joint is refused: the console would not know how it moves.
    for j in urdf.robot.joints:
        if j.type != "fixed" and j.name not in joints.values():
            raise UrdfError(
                f"{path}: {joint_xpath(j.name)} ({j.type}) is not a joint of a {variant} "
                f"five-bar (moving joints: {sorted(joints.values())})",
                value=j.name,
                allowed=sorted(joints.values()),
                where=joint_xpath(j.name),
            )
    by_link = {link: frame for frame, link in frame_links.items()}
    attached: dict[str, str] = {}
    for link in urdf.link_map:
        if link in moving_links:
            continue
        frame, _ = _fixed_frame_of(urdf, link, by_link)
        if frame is not None:
            attached[link] = frame
    closure = {n: n for n in ("lc1", "lc2") if attached.get(n) in ("link12", "link22")}
    return FiveBarTree(
        urdf=urdf,
        source=source,
        variant=variant,
        joints=joints,
        frame_links=frame_links,
        attached=attached,
        closure_links=closure,
    )
