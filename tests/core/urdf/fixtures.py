"""Small five-bar URDFs and xacros that the URDF tests write (the authors' shape, our numbers).

``five_bar_urdf`` writes a Forbal-2 or Forbal-5 tree like forbal_description/urdf/forbal*.xacro:
links 11/12 and 21/22 in planes y = -/+ ``plane_y``, the ee fixed to link 22 at the closed-loop
point, ring counter masses as ``<link>_cm`` children, and the two loop-closure markers. Keyword
arguments drop or change single elements so each refusal can be tested.
"""

from __future__ import annotations

from pathlib import Path

L = 0.2
PB = (0.016, 0.2275)
PLANE_Y = 0.0431
MOUNT_Z = 0.046


def inertial(mass: float, com: tuple[float, float, float], I: tuple[float, ...]) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = I
    x, y, z = com
    return (
        f'<inertial><origin xyz="{x} {y} {z}" rpy="0 0 0"/><mass value="{mass}"/>'
        f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="{ixy}" ixz="{ixz}" iyz="{iyz}"/>'
        "</inertial>"
    )


BODIES: dict[str, tuple[float, tuple[float, float, float], tuple[float, ...]]] = {
    "base": (0.5, (0.0, 0.0, 0.12), (5e-3, 5e-3, 1e-3, 0.0, -1e-6, 1e-6)),
    "mount": (0.45, (0.0, 0.0, 0.1), (4e-3, 4e-3, 1e-3, 0.0, 0.0, 0.0)),
    "link11": (0.29, (-0.005, 0.0, 0.002), (1.6e-4, 5.1e-3, 5.2e-3, -2e-5, 2e-5, 0.0)),
    "link12": (0.095, (0.12, 0.017, 0.002), (2.6e-5, 4.1e-4, 4.2e-4, -1.7e-5, 4e-6, 0.0)),
    "link21": (0.29, (-0.012, 0.0, 0.002), (1.7e-4, 5.4e-3, 5.5e-3, -1.9e-5, 2.3e-5, 0.0)),
    "link22": (0.15, (-0.023, -0.015, 0.002), (3.7e-5, 2.63e-3, 2.65e-3, -3e-6, -6e-6, 0.0)),
    "ee": (0.03, (0.002, 0.001, 0.0), (1.3e-5, 8.7e-6, 1.9e-5, 0.0, 0.0, 0.0)),
    "ee_motor": (0.1, (0.001, -0.012, -0.017), (2.7e-5, 1.6e-5, 2.7e-5, 0.0, 6e-7, 0.0)),
    "ee_imp": (0.003, (0.0, 0.0, -0.006), (2.8e-7, 5.5e-7, 6e-7, 0.0, 0.0, 0.0)),
}


def _link(name: str, drop_inertial: set[str], extra: str = "") -> str:
    if name in drop_inertial:
        return f'<link name="{name}">{extra}</link>'
    m, c, I = BODIES[name]
    return f'<link name="{name}">{inertial(m, c, I)}{extra}</link>'


def _joint(
    name: str,
    parent: str,
    child: str,
    xyz: tuple[float, float, float],
    axis: str,
    lim: tuple[float, float],
    *,
    rpy: str = "0 0 0",
    jtype: str = "revolute",
) -> str:
    x, y, z = xyz
    return (
        f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{x} {y} {z}" rpy="{rpy}"/><axis xyz="{axis}"/>'
        f'<limit lower="{lim[0]}" upper="{lim[1]}" effort="3" velocity="7"/></joint>'
    )


def _fixed(name: str, parent: str, child: str, xyz: tuple[float, float, float]) -> str:
    x, y, z = xyz
    return (
        f'<joint name="{name}" type="fixed"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{x} {y} {z}" rpy="0 0 0"/></joint>'
    )


def ring(parent: str, mass: float) -> str:
    """A steel ring counter mass on ``parent`` at (-l, 0, 0) (r 3.2 / 20 mm, like the authors')."""
    ri, ro, rho = 0.0032, 0.02, 8050.0
    t = mass / (rho * 3.141592653589793 * (ro**2 - ri**2))
    perp = mass * (3 * (ro**2 + ri**2) + 4 * t**2) / 12
    axial = mass * (ro**2 + ri**2) / 2
    link = (
        f'<link name="{parent}_cm">'
        f"{inertial(mass, (0.0, 0.0, 0.0), (perp, axial, perp, 0.0, 0.0, 0.0))}"
        f'<visual><origin xyz="0 0 0" rpy="1.5707963 0 0"/>'
        f'<geometry><cylinder radius="{ro}" length="{t}"/></geometry></visual></link>'
    )
    return link + _fixed(f"joint_{parent}_cm", parent, f"{parent}_cm", (-L, 0.0, 0.0))


def five_bar_xml(
    variant: str = "forbal2",
    *,
    drop_inertial: tuple[str, ...] = (),
    drop_joint: str | None = None,
    link12_length: float = L,
    extra: str = "",
    joint21_axis: str = "0 -1 0",
    rings: dict[str, float] | None = None,
    ee_mesh: str | None = None,
) -> str:
    """The URDF text of a small five-bar (see the module docstring)."""
    spatial = variant == "forbal5"
    drop = set(drop_inertial)
    top = "mount" if spatial else "base"
    mesh = f'<visual><geometry><mesh filename="{ee_mesh}"/></geometry></visual>' if ee_mesh else ""
    parts = ['<?xml version="1.0"?>', f'<robot name="small_{variant}">', '<link name="world"/>']
    names = ["base", "link11", "link12", "link21", "link22", "ee"]
    if spatial:
        names += ["mount", "ee_motor", "ee_imp"]
    parts += [_link(n, drop, mesh if n == "ee" else "") for n in names]
    parts += ['<link name="lc1"/>', '<link name="lc2"/>', '<link name="ee_mkr"/>']
    parts.append(_fixed("origin_to_base", "world", "base", (0.0, 0.0, 0.0)))
    joints = []
    if spatial:
        joints.append(_joint("joint0", "base", "mount", (0, 0, MOUNT_Z), "0 0 1", (-3.14, 3.14)))
        pbx = 0.0
    else:
        pbx = PB[0]
    joints += [
        _joint("joint11", top, "link11", (pbx, -PLANE_Y, PB[1]), "0 1 0", (-1.25, 1.45)),
        _joint("joint12", "link11", "link12", (L, 0, 0), "0 -1 0", (-2.9, 2.9)),
        _joint("joint21", top, "link21", (pbx, PLANE_Y, PB[1]), joint21_axis, (-1.5, 1.25)),
        _joint("joint22", "link21", "link22", (L, 0, 0), "0 1 0", (0.3, 2.9)),
    ]
    if spatial:
        joints += [
            _joint(
                "joint3",
                "ee",
                "ee_motor",
                (0.025, -0.019, 0.0),
                "0 0 -1",  # the authors' forbal5.xacro at 784823d (earlier versions: +z)
                (-2.0, 1.55),
                rpy="1.5707963267948966 -1.5707963267948966 0",
            ),
            _joint(
                "joint4",
                "ee_motor",
                "ee_imp",
                (0.019, -0.024, -0.019),
                "0 0 -1",
                (-3.14, 3.14),
                rpy="0 -1.5707963267948966 0",
            ),
        ]
    parts += [j for j in joints if drop_joint is None or f'name="{drop_joint}"' not in j]
    parts.append(_fixed("joint_lc1", "link12", "lc1", (link12_length, 2 * PLANE_Y - 0.041, 0)))
    parts.append(_fixed("joint_lc2", "link22", "lc2", (L, -0.041, 0)))
    parts.append(_fixed("joint_ee", "link22", "ee", (L, -0.041, 0)))
    parts.append(_fixed("joint_ee_mkr", "ee_imp" if spatial else "ee", "ee_mkr", (0, 0, 0)))
    for link, m in (rings or {}).items():
        parts.append(ring(link, m))
    parts.append(extra)
    parts.append("</robot>")
    return "\n".join(parts)


def write_package(root: Path, name: str = "lab_description") -> Path:
    """A ROS package folder ``root/src/<name>`` with a package.xml; returns it."""
    pkg = root / "src" / name
    (pkg / "urdf").mkdir(parents=True)
    (pkg / "meshes").mkdir()
    (pkg / "package.xml").write_text(
        f'<?xml version="1.0"?><package format="3"><name>{name}</name></package>\n'
    )
    return pkg
