"""Simulated vehicles that speak MAVLink like ArduPilot and PX4, synthetic camera, failure
injection, tlog record/replay, scenario runner and scoring."""
