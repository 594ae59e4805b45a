"""Where the shipped configuration lives: the ``configs`` package (package data,
read through importlib.resources, so a wheel install finds it too)."""

from __future__ import annotations

from configs import ROOT as CONFIGS
from configs import SCENARIOS

DEFAULT_SCENARIO = SCENARIOS / "study_a.yaml"

__all__ = ["CONFIGS", "DEFAULT_SCENARIO", "SCENARIOS"]
