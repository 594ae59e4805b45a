"""Where the shipped configuration lives (``configs/`` beside the packages)."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CONFIGS = REPO / "configs"
SCENARIOS = CONFIGS / "scenarios"
DEFAULT_SCENARIO = SCENARIOS / "study_a.yaml"
