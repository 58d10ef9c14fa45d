"""The checks of an option's value that every section's ``validate()`` uses.

A leaf module (it imports only :mod:`dsph_post.errors`), so that the stages, which define
their own sections, and :mod:`dsph_post.settings`, which collects the stages' sections,
need not import each other for them.
"""

from __future__ import annotations

import math
from typing import Any

from .errors import SettingsError


def shown(value: Any, limit: int = 40) -> str:
    """``value`` as a message shows it: its repr, shortened (a 400-digit integer)."""
    if isinstance(value, int) and not isinstance(value, bool):
        text = str(value)  # Python refuses str() beyond 4300 digits
        text = text if len(text) <= limit else f"{text[:12]}... ({len(text.lstrip('-'))} digits)"
        return text
    text = repr(value)
    if len(text) > limit:
        text = f"{text[: limit - 3]}..."
    kind = {list: "an array", dict: "a table"}.get(type(value))
    return f"{kind} {text}" if kind else text


def in_range(
    name: str,
    value: float,
    low: float | None = None,
    high: float | None = None,
    *,
    open_low: bool = False,
    open_high: bool = False,
    why: str = "",
) -> None:
    """Raise :class:`SettingsError` unless ``value`` is finite and within ``[low, high]``.

    ``open_low`` / ``open_high`` exclude the ends; ``why`` follows the message (what the
    bound protects). The message names the key, ``name`` (``section.key``).
    """
    if isinstance(value, float) and not math.isfinite(value):
        raise SettingsError(f"{name} must be a finite number, got {value}")
    below = low is not None and (value <= low if open_low else value < low)
    above = high is not None and (value >= high if open_high else value > high)
    if below or above:
        if low == 0 and open_low and high is None:
            bounds = "positive"
        elif high is None:
            bounds = f"{'>' if open_low else '>='} {low:g}"
        elif low is None:
            bounds = f"{'<' if open_high else '<='} {high:g}"
        else:
            bounds = f"in {'(' if open_low else '['}{low:g}, {high:g}{')' if open_high else ']'}"
        raise SettingsError(f"{name} must be {bounds}, got {shown(value)}{why}")


def choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    """Raise :class:`SettingsError` unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise SettingsError(f"{name} must be one of {', '.join(allowed)}; got {shown(value)}")
