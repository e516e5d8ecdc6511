"""URDF both ways: import a lab's URDF/xacro as a robot file, export ours for RViz or MuJoCo.

See ``docs/urdf.md``. Modules: :mod:`~forbal_core.urdf.packages` (ROS package lookup),
:mod:`~forbal_core.urdf.source` (read, xacro), :mod:`~forbal_core.urdf.shape` (find the five-bar).
"""
