"""Fault specs a scenario can inject, and the fault report."""
