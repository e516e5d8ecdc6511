"""The ``<ros2_control>`` block of a URDF: servo IDs, gains and the bus, both ways.

The authors drive their arm with the ``dynamixel_hardware/DynamixelHardware`` plugin
(forbal_description/urdf/forbal2.ros2_control.xacro, forbal5.ros2_control.xacro): hardware
params ``usb_port`` and ``baud_rate``, per joint ``id`` and the control-table gains
``Position_P_Gain``, ``Position_I_Gain``, ``Position_D_Gain``, ``Velocity_P_Gain``,
``Velocity_I_Gain``. Importing reads them into the robot file's servos and bus; exporting writes
the same block, so the exported URDF runs on their ROS 2 set-up as well.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from lxml import etree

from forbal_core.errors import UrdfError
from forbal_core.robot import Robot
from forbal_core.urdf.shape import joint_xpath, urdf_joint_candidates

PLUGIN = "dynamixel_hardware/DynamixelHardware"
#: Control-table parameter -> Servo field.
GAIN_PARAMS = {
    "Position_P_Gain": "position_p_gain",
    "Position_I_Gain": "position_i_gain",
    "Position_D_Gain": "position_d_gain",
    "Velocity_P_Gain": "velocity_p_gain",
    "Velocity_I_Gain": "velocity_i_gain",
}


@dataclass(frozen=True)
class Ros2Joint:
    """One ``<joint>`` of the block: its URDF name and the Servo fields it sets."""

    urdf_name: str
    fields: dict[str, int]


@dataclass(frozen=True)
class Ros2Control:
    """A dynamixel ``<ros2_control>`` block.

    Attributes:
        joints: Console joint name -> what the block sets for it.
        baud: ``baud_rate`` (bit/s), if given.
        port: ``usb_port``, if given.
        notes: Params or joints it skipped.
    """

    joints: dict[str, Ros2Joint]
    baud: int | None = None
    port: str | None = None
    notes: list[str] = field(default_factory=list)


def _int(text: str | None, where: str, path: Path) -> int:
    try:
        return int(str(text).strip())
    except ValueError as exc:
        raise UrdfError(
            f"{path}: {where} = {text!r}: not an integer", value=text, where=where
        ) from exc


def read_ros2_control(
    root: etree._Element, *, joints: Sequence[str], path: Path
) -> Ros2Control | None:
    """The dynamixel block of ``root`` (None when there is none).

    Raises:
        UrdfError: A param that should be an integer is not.
    """
    blocks = [
        b
        for b in root.iter("ros2_control")
        if (b.findtext("hardware/plugin") or "").strip() == PLUGIN
    ]
    if not blocks:
        return None
    block = blocks[0]
    hw = {p.get("name"): (p.text or "").strip() for p in block.findall("hardware/param")}
    by_urdf = {cand: j for j in joints for cand in urdf_joint_candidates(j)}
    out: dict[str, Ros2Joint] = {}
    notes: list[str] = []
    for el in block.findall("joint"):
        name = el.get("name") or "?"
        ours = by_urdf.get(name)
        if ours is None:
            notes.append(f"<ros2_control> {joint_xpath(name)}: not a Forbal joint, skipped")
            continue
        params = {p.get("name"): p.text for p in el.findall("param")}
        fields: dict[str, int] = {}
        if "id" in params:
            fields["id"] = _int(params["id"], f"ros2_control/{joint_xpath(name)}/param[id]", path)
        for param, key in GAIN_PARAMS.items():
            if param in params:
                where = f"ros2_control/{joint_xpath(name)}/param[{param}]"
                fields[key] = _int(params[param], where, path)
        out[ours] = Ros2Joint(urdf_name=name, fields=fields)
    baud = (
        _int(hw["baud_rate"], "ros2_control/hardware/param[baud_rate]", path)
        if hw.get("baud_rate")
        else None
    )
    return Ros2Control(joints=out, baud=baud, port=hw.get("usb_port") or None, notes=notes)


def write_ros2_control(robot: Robot, urdf_names: dict[str, str], *, name: str) -> etree._Element:
    """A ``<ros2_control>`` element for ``robot``'s servos (the authors' layout).

    Args:
        robot: Servos (IDs, gains) and bus (baud, port).
        urdf_names: Console joint -> URDF joint name.
        name: The block's ``name`` attribute.
    """
    el = etree.Element("ros2_control", name=name, type="system")
    hw = etree.SubElement(el, "hardware")
    etree.SubElement(hw, "plugin").text = PLUGIN
    port = robot.bus.port or "/dev/ttyUSB0"
    etree.SubElement(hw, "param", name="usb_port").text = port
    etree.SubElement(hw, "param", name="baud_rate").text = str(int(robot.bus.baud))
    for s in robot.servos:
        j = etree.SubElement(el, "joint", name=urdf_names[s.joint])
        etree.SubElement(j, "param", name="id").text = str(s.id)
        for iface in ("position", "velocity"):
            etree.SubElement(j, "command_interface", name=iface)
        for iface in ("position", "velocity", "effort"):
            etree.SubElement(j, "state_interface", name=iface)
        for param, key in GAIN_PARAMS.items():
            value = getattr(s, key, None)
            if value is not None:
                etree.SubElement(j, "param", name=param).text = str(int(value))
    return el
