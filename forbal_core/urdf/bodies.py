"""Bodies and counter masses of an imported URDF: each link's ``<inertial>`` in its console frame.

A link that carries a console frame gives that frame's body (named as in the shipped robot
files); any other link with mass, fixed to a frame, becomes a body of its own; ``<link>_cm``
links fixed to links 11, 21 and 22 are the counter-mass rings (the authors' ``ringmass`` macro).
Where a link's frame is only rotated against ours (the authors' ``ee_motor``), the CAD numbers are
kept as written, with ``rpy_rad`` saying how that frame sits in ours.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from forbal_core.errors import UrdfError
from forbal_core.robot import COUNTER_MASS_LINKS, Robot
from forbal_core.urdf.shape import FiveBarTree, link_xpath
from forbal_core.urdf.transforms import rpy_of

Array = NDArray[np.float64]

#: Body name of the link that carries each console frame (the names of the shipped files).
FRAME_BODY = {
    "base": "base",
    "mount": "mount",
    "link11": "link11",
    "link12": "link12",
    "link21": "link21",
    "link22": "link22",
    "ee": "ee",
    "motor": "ee_motor",
    "implement": "implement",
}


def inertial_of(tree: FiveBarTree, link: str) -> tuple[float, Array, Array] | None:
    """(mass, CoM in the link frame, inertia tensor about the CoM in the link frame) of URDF
    ``link``, None when it has no ``<inertial>``.

    Raises:
        UrdfError: An ``<inertial>`` without ``<mass>`` or without ``<inertia ixx iyy izz>``
            (yourdfpy would silently put 1.0 in a missing diagonal entry).
    """
    el = tree.source.root.find(f"link[@name='{link}']")
    inertial = None if el is None else el.find("inertial")
    if inertial is None:
        return None
    where = f"{link_xpath(link)}/inertial"
    mass_el = inertial.find("mass")
    if mass_el is None or mass_el.get("value") is None:
        raise UrdfError(f"{tree.source.path}: {where} has no <mass value=...>", where=where)
    inertia_el = inertial.find("inertia")
    missing = (
        ["ixx", "iyy", "izz"]
        if inertia_el is None
        else [k for k in ("ixx", "iyy", "izz") if inertia_el.get(k) is None]
    )
    if missing:
        raise UrdfError(
            f"{tree.source.path}: {where}/inertia lacks {missing} (a tensor about the CoM, "
            "kg m^2, is needed for the dynamics)",
            value=missing,
            where=f"{where}/inertia",
        )
    model = tree.urdf.link_map[link].inertial
    mass = float(model.mass)
    if not np.isfinite(mass) or mass < 0.0:
        raise UrdfError(
            f"{tree.source.path}: {where}/mass = {mass}: must be >= 0 kg",
            value=mass,
            allowed=(0.0, None),
            where=f"{where}/mass",
        )
    origin = np.eye(4) if model.origin is None else np.asarray(model.origin, dtype=float)
    R = origin[:3, :3]
    I_link = R @ np.asarray(model.inertia, dtype=float) @ R.T
    return mass, origin[:3, 3].copy(), I_link


def _frame_body(
    tree: FiveBarTree, link: str, T_frame_link: Array, R_data: Array | None
) -> tuple[float, dict[str, Any]] | None:
    """A body entry for URDF ``link`` rigidly in a console frame.

    ``T_frame_link`` is the link's pose in the console frame. When the link frame is only
    rotated (``R_data`` given: no offset), the CAD numbers are kept as the URDF writes them, with
    ``rpy_rad`` saying how that frame sits in ours; otherwise they are converted.
    """
    got = inertial_of(tree, link)
    if got is None:
        return None
    mass, com_link, I_link = got
    if mass == 0.0:
        return None
    if R_data is not None and not np.allclose(R_data, np.eye(3), atol=1e-12):
        entry = {
            "com_m": com_link.tolist(),
            "inertia_kg_m2": _inertia_dict(I_link),
            "rpy_rad": rpy_of(R_data).tolist(),
        }
    else:
        R, p = T_frame_link[:3, :3], T_frame_link[:3, 3]
        entry = {
            "com_m": (p + R @ com_link).tolist(),
            "inertia_kg_m2": _inertia_dict(R @ I_link @ R.T),
        }
    return mass, {"mass_kg": mass, **entry}


def _inertia_dict(I: Array) -> dict[str, float]:
    return {
        "ixx": float(I[0, 0]),
        "iyy": float(I[1, 1]),
        "izz": float(I[2, 2]),
        "ixy": float(I[0, 1]),
        "ixz": float(I[0, 2]),
        "iyz": float(I[1, 2]),
    }


def _ring(tree: FiveBarTree, link: str, mass: float, I: Array) -> dict[str, Any]:
    """Ring geometry from the authors' ``ringmass`` shape: a cylinder visual (outer radius,
    thickness) and the axial inertia ``m (ro^2 + ri^2) / 2`` give the inner radius."""
    model = tree.urdf.link_map[link]
    for v in model.visuals:
        cyl = v.geometry.cylinder if v.geometry is not None else None
        if cyl is None:
            continue
        ro, t = float(cyl.radius), float(cyl.length)
        ri2 = 2.0 * float(I[1, 1]) / mass - ro * ro
        if ri2 < -1e-9 or t <= 0.0 or ri2 >= ro * ro:
            break
        ri = float(np.sqrt(max(ri2, 0.0)))
        return {
            "ring_radii_m": [ri, ro],
            "ring_density_kg_m3": mass / (np.pi * (ro * ro - ri * ri) * t),
        }
    return {"ring_inertia_kg_m2_per_kg": (np.diag(I) / mass).tolist()}


def read_bodies(
    tree: FiveBarTree, fixed: Mapping[str, tuple[Array, Array]]
) -> tuple[dict[str, Any], dict[str, tuple[float, Array, Array, str]], dict[str, str], list[str]]:
    """Bodies by name, counter-mass rings by link, comments, notes."""
    bodies: dict[str, Any] = {}
    rings: dict[str, tuple[float, Array, Array, str]] = {}
    comments: dict[str, str] = {}
    notes: list[str] = []
    by_link = {link: frame for frame, link in tree.frame_links.items()}
    for frame, link in tree.frame_links.items():
        if inertial_of(tree, link) is None:
            raise UrdfError(
                f"{tree.source.path}: {link_xpath(link)} (the {frame} frame) has no <inertial>: "
                "mass, CoM and inertia of every body are needed for balance and dynamics",
                where=f"{link_xpath(link)}/inertial",
            )
    for link, (R, p) in fixed.items():
        frame = by_link.get(link) or tree.attached[link]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        got = inertial_of(tree, link)
        if got is None or got[0] == 0.0:
            continue
        mass, com_link, I_link = got
        if (
            link not in by_link
            and link.endswith("_cm")
            and frame in COUNTER_MASS_LINKS
            and frame not in rings
        ):
            rings[frame] = (mass, p + R @ com_link, R @ I_link @ R.T, link)
            continue
        R_data = R if np.linalg.norm(p) < 1e-12 else None
        entry = _frame_body(tree, link, T, R_data)
        if entry is None:
            continue
        body_name = FRAME_BODY[frame] if link in by_link else link
        if body_name in bodies:
            body_name = link
        bodies[body_name] = {"frame": frame, **entry[1]}
        comments[f"bodies.{body_name}"] = f"{link_xpath(link)}/inertial"
    if not bodies:
        raise UrdfError(f"{tree.source.path}: no link has a mass", where="link/inertial")
    return bodies, rings, comments, notes


def counter_masses_from(
    base: Robot,
    rings: Mapping[str, tuple[float, Array, Array, str]],
    set_name: str,
    tree: FiveBarTree,
    comments: dict[str, str],
    notes: list[str],
) -> dict[str, Any]:
    cm: dict[str, Any] = base.counter_masses.model_dump(mode="json", exclude_none=True)
    if not rings:
        notes.append("no <link>_cm counter-mass links: counter masses kept from the template")
        return cm
    positions = dict(cm["position_m"])
    values: dict[str, float] = {}
    for link in COUNTER_MASS_LINKS:
        if link in rings:
            mass, com, _I, urdf_link = rings[link]
            positions[link] = com.tolist()
            values[link] = mass
            comments[f"counter_masses.sets.{set_name}.{link}"] = f"{link_xpath(urdf_link)}"
        else:
            values[link] = 0.0
    heaviest = max(rings.values(), key=lambda r: r[0])
    cm.pop("ring_radii_m", None)
    cm.pop("ring_inertia_kg_m2_per_kg", None)
    cm.update(_ring(tree, heaviest[3], heaviest[0], heaviest[2]))
    cm["position_m"] = positions
    cm["sets"] = dict(cm["sets"]) | {set_name: values}
    cm["default"] = set_name
    comments["counter_masses.position_m"] = "the <link>_cm links' origins"
    return cm
