"""Mechanical scanning sonar (Blue Robotics Ping360): protocol, logs, live acquisition and mapping."""
