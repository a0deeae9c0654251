"""Device readers and live links: DVL A50, IMU, depth, GPS, magnetometer, MAVLink out, emulators.

Light on imports (numpy, scipy.io, pyserial, pymavlink only where used): runs on a vehicle computer.
"""
