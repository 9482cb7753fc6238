"""Perturbation-based extremum seeking control (ESC) for ROS 2.

Layout: ``esc_ros.core`` holds the ROS-free schemes, their configuration and the controller's
operating policy; ``esc_ros.nodes`` the thin rclpy adapters around it; ``esc_ros.recording``
MCAP writing and reading; ``esc_ros.analysis`` verify, replay, plot and the Foxglove layout of
recorded runs; ``esc_ros.tuning`` the tune (experiment, model, design, verification);
``esc_ros.offline`` the closed loop in plain Python and its samples as a bag;
``esc_ros.sweep`` many offline runs at once; ``esc_ros.launcher`` our nodes started as
processes (the demo, two hosts, lifecycle calls); ``esc_ros.cli`` the ``esc_ros`` command;
``esc_ros/config`` the shipped params files, sweep specs and the Foxglove layout (package
data). The plant models are the sibling package ``plant_sim``; what both share (the base
exception, the parameter-table machinery) is ``esc_common``, so plant_sim never imports esc_ros.
"""

__version__ = "0.1.0"
