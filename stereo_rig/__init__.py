"""The rig: from cameras to synchronised, calibrated, timestamped stereo pairs.

Imports neither `recon` nor `visnav`; only numpy and OpenCV at import time.
"""
