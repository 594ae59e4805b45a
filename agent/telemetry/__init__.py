"""Rerun telemetry: the agent's logging, its config, and the .rrd helpers."""
