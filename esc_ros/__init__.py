"""Perturbation-based extremum seeking control (ESC) for ROS 2.

Layout: ``esc_ros.core`` holds the ROS-free schemes and their configuration, ``esc_ros.nodes``
the thin rclpy adapters, ``esc_ros.recording`` MCAP writing and reading, ``esc_ros.analysis``
verification of recorded runs, and ``esc_ros.cli`` the ``esc_ros`` command.
"""

__version__ = "0.1.0"
