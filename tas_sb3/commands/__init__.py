"""CLI subcommands, one module each (see tas_sb3.cli)."""

from __future__ import annotations

import json
from typing import Any


def parse_key_values(items: list[str]) -> dict[str, Any]:
    """``--hyperparams`` items: ``["a:1", "b:[64, 64]", "c:text"]`` -> ``{"a": 1, "b": [64, 64],
    "c": "text"}`` (JSON values, plain strings otherwise)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition(":")
        if not sep:
            raise SystemExit(f"--hyperparams expects KEY:VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out
