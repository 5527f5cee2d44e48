"""Value checks the schemas' __post_init__ run: each names the key and what is allowed (ConfigError)."""
from __future__ import annotations

import math
from typing import Any

from pipeline.errors import ConfigError


def finite_number(value) -> bool:
    """A real number (not a bool, a string or None) that is neither NaN nor infinite: values read from JSON."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def choice(key: str, value: Any, allowed) -> None:
    if value not in allowed:
        raise ConfigError(f"{key}={value!r} is not allowed; choose one of: {', '.join(map(str, allowed))}")


def positive(key: str, value: float, strict: bool = True) -> None:
    if not math.isfinite(value) or value < 0 or (strict and value == 0):  # NaN passes no comparison
        raise ConfigError(f"{key}={value!r} must be a finite number {'> 0' if strict else '>= 0'}")


def in_range(key: str, pair: list, low: float | None = None) -> None:
    if (len(pair) != 2 or not all(map(math.isfinite, pair)) or pair[0] > pair[1]
            or (low is not None and pair[0] < low)):
        bound = f" with low >= {low}" if low is not None else ""
        raise ConfigError(f"{key}={list(pair)!r} must be [low, high] of finite numbers with low <= high{bound}")
