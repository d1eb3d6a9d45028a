"""Writing MJCF text: the number formatting every scene and task model shares."""

from __future__ import annotations


def numbers(*values: float) -> str:
    """Space-separated MJCF numbers, 6 significant digits: ``numbers(0.1, 0, 2.5) == "0.1 0 2.5"``."""
    return " ".join(f"{float(v):.6g}" for v in values)
