"""Bringing a rig up: the hardware tools (scan, check, monitor, identify), calibration, rig
files edited and generated, certificates, the workspace map."""
