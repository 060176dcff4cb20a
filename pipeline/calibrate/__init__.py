"""Calibration of the rig from calibration sessions (pattern set ``gray-colrow-inv``)."""
