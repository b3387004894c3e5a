"""ROS 2 drivers (the ``ros2`` extra: ``pip install 'uvc-mission[ros2]'``).

One module per job: :mod:`~drivers.ros2.runtime` (the process's one rclpy context, node
and executor thread, shared by every ros2 driver through ``DriverContext.shared``),
:mod:`~drivers.ros2.drive` (``drive.ros2``: ``cmd_vel`` / ``odom``),
:mod:`~drivers.ros2.safety` (``safety.ros2``: ``std_msgs/Bool`` inputs),
:mod:`~drivers.ros2.lamp` (``lamp.ros2``: command and state topics),
:mod:`~drivers.ros2.localisation` (the map pose from ``amcl_pose`` and its covariance gate),
:mod:`~drivers.ros2.nav2` (the ``nav2`` navigator), :mod:`~drivers.ros2.mapsource` (a
room from the ``map`` topic), :mod:`~drivers.ros2.status` (diagnostics and the dose map
out), :mod:`~drivers.ros2.simtime` (ROS time from ``/clock`` as the injected clock),
:mod:`~drivers.ros2.settings` (``[ros2]`` and the topic type; no ROS import) and
:mod:`~drivers.ros2.testbot` (the test robot node: the sim world behind those topics).

Importing this package needs nothing from ROS; the modules that talk to ROS import rclpy
at their top through :mod:`drivers.ros2.runtime`, which says how to install it when it is
missing (the driver registry turns that into one line naming the configured kind).
"""
