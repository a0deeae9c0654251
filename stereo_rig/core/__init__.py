"""The shared core every package may import: typed configuration and bounds (config), the error base
(errors), the Trajectory type and its time association (trajectory), strict JSON (jsonio), atomic file
writes (files), geodesy and logging (log)."""
