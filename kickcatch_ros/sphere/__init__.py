"""Rotating sphere micromirror (second paper): parameters and pure physics, no rclpy."""
