"""Where the project's bundled data lives (maps, scenarios, controller banks, shipped models)."""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(os.environ.get("HCTRL_HOME", Path(__file__).resolve().parents[1]))
MAPS_DIR = ROOT / "maps"
SCENARIOS_DIR = ROOT / "scenarios"
CONTROLLERS_DIR = ROOT / "controllers"
MODELS_DIR = ROOT / "models"
