"""The authors' planar IK (forbal5.cpp) and how far the links' plane offsets move the tool from it.

The authors solve Forbal-5 as if the implement point lay in the mount's radial plane:
``q0 = atan2(y, x)``, joint 3 = the point minus ``RotY(-pitch) (0.024, 0, 0.019)`` (the y part of
the joint 3 -> 4 offset dropped), then the five-bar closed form, ``q3 = -q11 - pitch`` and
``q4 = yaw - q0``. On their arm the links sit at y = -/+43.1 mm and joint 4 at +2.1 mm
(forbal5.xacro), so their joints put the implement point ``geometry.implement_y_m`` to the side
of where it was asked; :func:`forbal_core.kinematics.ik` solves the offset exactly. On Forbal-2
every offset is along the joint axes and the planar closed form is exact in x and z.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from forbal_core.kinematics import fk, ik, wrap_angle
from forbal_core.robot import Robot

Array = NDArray[np.float64]


def _in_one_plane(robot: Robot) -> Robot:
    """``robot`` with every plane offset removed: the model the authors' IK solves."""
    g = robot.geometry
    mx, _, mz = g.implement_offset_m
    flat = g.model_copy(
        update={
            "joint_y_m": [0.0, 0.0],
            "ee_y_offset_m": 0.0,
            "tool_y_offset_m": 0.0,
            "implement_offset_m": [mx, 0.0, mz],
        }
    )
    return robot.model_copy(update={"geometry": flat})


def authors_ik(robot: Robot, poses: ArrayLike) -> Array:
    """Joints ``(..., n_joints)`` rad from the authors' planar IK (plane offsets ignored).

    Raises:
        KinematicsError: A pose the planar model cannot reach (as ``kinematics.ik``).
    """
    q = ik(_in_one_plane(robot), poses)
    if robot.is_spatial:
        q[..., 4] = wrap_angle(q[..., 4])
    return q


def plane_offset_error_m(robot: Robot, poses: ArrayLike) -> Array:
    """Where the real arm puts the tool with the authors' planar joints, minus the target.

    Args:
        robot: The robot model (with its plane offsets).
        poses: Target poses ``(..., n_pose)`` (m, rad), reachable by the planar model.

    Returns:
        Position error ``(..., 3)`` m in O: Forbal-2 ``(dx, 0, dz)`` (always zero), Forbal-5
        ``(dx, dy, dz)`` of the implement point (``|implement_y_m|`` long, across the radial
        plane). The orientation (pitch, yaw) is reached exactly in both models.
    """
    P = np.asarray(poses, dtype=float)
    reached = fk(robot, authors_ik(robot, P))
    if robot.is_spatial:
        return reached[..., :3] - P[..., :3]
    d = reached - P
    return np.stack([d[..., 0], np.zeros_like(d[..., 0]), d[..., 1]], axis=-1)
