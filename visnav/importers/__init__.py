"""Importers: logs users already have (ArduPilot DataFlash, MAVLink tlog, ...) into dive folders."""
