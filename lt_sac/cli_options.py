"""What the command lines share: ``NAME=VALUE`` options with JSON values, and their error type."""
from __future__ import annotations

import json
from typing import Any, Sequence

from lt_sac.config import hashable


class UsageError(ValueError):
    """Bad input from the command line."""


def parse_value(text: str) -> Any:
    """``text`` as JSON (lists become tuples, so that configs stay hashable), else the string."""
    try:
        return hashable(json.loads(text))
    except json.JSONDecodeError:
        return text


def option_pairs(items: Sequence[str], flag: str) -> dict[str, Any]:
    """``{NAME: value}`` of ``NAME=VALUE`` items given with ``flag``; UsageError naming a bad one."""
    out = {}
    for item in items:
        if "=" not in item:
            raise UsageError(f"{flag} {item!r} must look like NAME=VALUE")
        name, value = item.split("=", 1)
        out[name.strip()] = parse_value(value)
    return out
