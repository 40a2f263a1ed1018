"""robot_transfer package."""
