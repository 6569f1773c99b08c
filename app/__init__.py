"""Processes around the control core: the control loop, the command line."""
