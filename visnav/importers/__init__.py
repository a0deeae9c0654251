"""Importers: logs users already have (ArduPilot DataFlash, MAVLink tlog, ROS bags, NMEA) into dive folders."""

PAIR_TOLERANCE_S = 0.005       # default largest stamp offset (s) of a bag's left and right image in a pair
