"""CLI subcommands, one module each (see tas_sb3.cli)."""

from __future__ import annotations

import argparse
import json
import shlex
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


def command_line(command: str, args: argparse.Namespace) -> str:
    """The ``tas-sb3 <command>`` line these parsed arguments stand for (for ``command.txt``)."""
    parts = ["tas-sb3", command]
    for key, value in vars(args).items():
        if key in ("command", "func") or value is None or value is False or value == []:
            continue
        flag = "--" + key.replace("_", "-")
        if value is True:
            parts.append(flag)
        elif isinstance(value, list):
            parts += [flag, *(shlex.quote(str(v)) for v in value)]
        else:
            parts += [flag, shlex.quote(str(value))]
    return " ".join(parts)
