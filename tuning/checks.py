"""The checks every part of an experiment file goes through, each failing as one
ConfigError line that names where (`where`) and, for a misspelling, the closest valid name."""

import difflib
import math
from typing import Any

from tuning.errors import ConfigError


def closest(name: str, valid: list[str] | tuple[str, ...]) -> str:
    match = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
    return f" (did you mean {match[0]!r}?)" if match else ""


def check_keys(given: dict, valid: tuple[str, ...] | list[str], where: str) -> None:
    for key in given:
        if key not in valid:
            raise ConfigError(f"{where}: unknown key {key!r}{closest(str(key), valid)}")


def require_type(value: Any, expected: type | tuple[type, ...], where: str) -> None:
    if isinstance(value, bool) and expected in (int, float, (int, float)):
        ok = False
    else:
        ok = isinstance(value, expected)
    if not ok:
        names = expected.__name__ if isinstance(expected, type) else " or ".join(t.__name__ for t in expected)
        raise ConfigError(f"{where}: expected {names}, got {value!r} ({type(value).__name__})")


def check_range(value: float, low: float, high: float | None, low_allowed: bool, where: str) -> None:
    above_low = value >= low if low_allowed else value > low  # False for NaN
    if not above_low or (high is not None and not value <= high) or not math.isfinite(value):
        if high is not None:
            bounds = f"in [{low}, {high}]"
        elif low == 0:
            bounds = "non-negative" if low_allowed else "positive"
        else:
            bounds = f"at least {low}"
        raise ConfigError(f"{where} must be {bounds}, got {value}")
