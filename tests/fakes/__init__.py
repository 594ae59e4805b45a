"""Fake devices that speak the real protocols, for driver tests (no mocks)."""
