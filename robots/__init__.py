"""Robot assets (MJCF, anthropometry, CAN database), shipped as package data. ``ROOT`` is this folder."""

from pathlib import Path

ROOT = Path(__file__).resolve().parent
