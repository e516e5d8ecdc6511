"""URDF both ways: import a lab's URDF/xacro as a robot file, export ours for RViz or MuJoCo.

See ``docs/urdf.md``. Modules: :mod:`~forbal_core.urdf.packages` (ROS package lookup),
:mod:`~forbal_core.urdf.source` (read, xacro), :mod:`~forbal_core.urdf.shape` (find the five-bar),
:mod:`~forbal_core.urdf.importer` and :mod:`~forbal_core.urdf.bodies` (URDF -> robot model),
:mod:`~forbal_core.urdf.exporter` (robot model -> URDF), :mod:`~forbal_core.urdf.ros2_control`
(servo IDs, gains, baud).
"""
