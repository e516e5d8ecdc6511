"""``forbal robot``: robot files and URDF, both ways.

``forbal robot import-urdf FILE [-o robot.toml]`` builds a robot file from a lab's URDF or xacro
(the authors' forbal_description/urdf/forbal5.urdf.xacro works as it is);
``forbal robot export-urdf [--robot R] [-o robot.urdf]`` writes ours for RViz, MuJoCo or the
authors' ROS 2 set-up. See docs/urdf.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from forbal_core.commands._common import add_robot_option
from forbal_core.errors import ForbalError


def register(subparsers: Any) -> None:
    """Add the ``robot`` subcommand and its ``import-urdf`` / ``export-urdf`` actions."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "robot",
        help="robot files: import a lab's URDF/xacro, export ours as URDF",
        description="Convert between robot files and URDF (docs/urdf.md).",
    )
    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    imp = sub.add_parser(
        "import-urdf",
        help="build a robot file from a URDF or xacro",
        description="Read a Forbal five-bar from a URDF or xacro (bodies, masses, CoMs, inertia "
        "tensors, joints, limits, counter-mass rings, a dynamixel <ros2_control> block) and "
        "write a robot file. Refused, and nothing written, if it is not a Forbal five-bar of "
        "the authors' shape or lacks an inertial.",
    )
    imp.add_argument("file", help="the .urdf, .xacro or .urdf.xacro file")
    imp.add_argument("-o", "--output", help="robot file to write (default: print it)")
    imp.add_argument("--force", action="store_true", help="overwrite --output if it exists")
    imp.add_argument(
        "--template",
        help="robot (forbal2, forbal5 or a file) for what a URDF does not hold: motors, "
        "friction, speed limit (default: the shipped model of the URDF's variant)",
    )
    imp.add_argument("--name", help="name of the new robot (default: the URDF's robot name)")
    imp.add_argument(
        "--package-path",
        action="append",
        default=[],
        metavar="DIR",
        help="folder to find ROS packages in for $(find pkg) and package:// (repeatable; "
        "ROS_PACKAGE_PATH, AMENT_PREFIX_PATH and the file's own folders are searched too)",
    )
    imp.add_argument(
        "--arg",
        action="append",
        default=[],
        metavar="NAME:=VALUE",
        help="a xacro argument, as for the xacro command (repeatable)",
    )
    imp.set_defaults(func=run_import)
    exp = sub.add_parser(
        "export-urdf",
        help="write a robot's URDF (RViz, MuJoCo, the authors' ROS 2 set-up)",
        description="Write the robot as a URDF tree with the authors' link and joint names; "
        "the passive joints joint12/joint22 and the markers lc1/lc2 say how the loop closes.",
    )
    add_robot_option(exp)
    exp.add_argument("-o", "--output", help="URDF file to write (default: print it)")
    exp.add_argument(
        "--counter-masses",
        default=None,
        metavar="SET",
        help="counter-mass set written as <link>_cm rings (default: the file's; none: no rings)",
    )
    exp.add_argument(
        "--ros2-control",
        action="store_true",
        help="add the dynamixel_hardware <ros2_control> block (servo IDs, gains, baud)",
    )
    exp.add_argument(
        "--mesh-uri",
        choices=("path", "file", "package"),
        default="path",
        help="mesh file names: absolute path (MuJoCo, yourdfpy), file:// or package://pkg/... "
        "of the ROS package the meshes sit in (RViz, robot_state_publisher; default: path)",
    )
    exp.set_defaults(func=run_export)


def _xacro_args(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition(":=")
        if not sep or not name:
            raise ForbalError(f"--arg {item!r}: expected NAME:=VALUE", value=item, where="--arg")
        out[name] = value
    return out


def _refuse_existing(path: Path, force: bool) -> None:
    if path.exists() and not force:
        raise ForbalError(
            f"{path} exists: pass --force to overwrite it", value=str(path), where="--output"
        )


def run_import(args: argparse.Namespace) -> int:
    """Import the URDF and write (or print) the robot file; returns 0."""
    from forbal_core.robot_toml import robot_toml
    from forbal_core.urdf.importer import import_urdf

    out = Path(args.output) if args.output else None
    if out is not None:
        _refuse_existing(out, args.force)
    result = import_urdf(
        args.file,
        template=args.template,
        name=args.name,
        package_paths=args.package_path,
        xacro_args=_xacro_args(args.arg),
    )
    text = robot_toml(result.data, header=result.header, comments=result.comments)
    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    if out is None:
        sys.stdout.write(text)
        return 0
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(out)
    r = result.robot
    print(
        f"wrote {out}: {r.name} ({r.variant}), {len(r.bodies)} bodies, "
        f"{sum(b.mass_kg for b in r.bodies.values()):.4f} kg without counter masses",
        file=sys.stderr,
    )
    return 0


def run_export(args: argparse.Namespace) -> int:
    """Write (or print) the robot's URDF; returns 0."""
    from forbal_core.robot import load_robot
    from forbal_core.urdf.exporter import export_urdf, write_urdf

    robot = load_robot(args.robot)
    result = export_urdf(
        robot,
        counter_masses=args.counter_masses,
        ros2_control=args.ros2_control,
        mesh_uri=args.mesh_uri,
    )
    if not args.output:
        sys.stdout.write(result.xml)
        return 0
    out = write_urdf(result, args.output)
    print(f"wrote {out}: {robot.name} ({robot.variant})", file=sys.stderr)
    return 0
