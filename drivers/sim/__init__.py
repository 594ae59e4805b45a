"""Simulated devices fed by the sim bridge over Zenoh, their wire format and q faults."""
