"""Checking a value against what is allowed, with a message that names both. No ROS here."""

from __future__ import annotations

import math


def check_value(name: str, value, bounds, kind) -> None:
    """Raise ValueError unless ``value`` is a finite ``kind`` within inclusive ``bounds``."""
    low, high = bounds
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number in [{low}, {high}], got {value!r}")
    if kind is int and not isinstance(value, int):
        raise ValueError(f"{name} must be a whole number in [{low}, {high}], got {value!r}")
    if not math.isfinite(value) or not low <= value <= high:
        raise ValueError(f"{name} must be in [{low}, {high}], got {value!r}")
