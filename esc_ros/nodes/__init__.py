"""Thin rclpy adapters around the core: plant, controller and recorder nodes."""
