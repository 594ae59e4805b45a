"""Tick recording, bit-for-bit replay and MCAP export (issue 11; docs/replay.md)."""
