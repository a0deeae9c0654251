"""Device links: A50 serial sentences, live transports, SONIA pool runs, the autopilot over MAVLink (in and
out), emulators. The dive's file readers and the line parsers they share with the live links are in
stereo_rig.dive.

Light on imports (numpy, scipy.io, pyserial, pymavlink only where used): runs on a vehicle computer.
"""
