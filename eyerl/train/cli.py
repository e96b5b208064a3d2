"""Recipe command lines: ``--preset NAME`` picks a frozen config, every field stays overridable."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping, Sequence
from typing import TypeVar

import tyro

T = TypeVar("T")


def preset_cli(
    presets: Mapping[str, T],
    default: str,
    args: Sequence[str] | None = None,
    description: str | None = None,
) -> T:
    """Parse ``--preset NAME`` (default ``default``), then the config's fields with tyro, starting
    from that preset (``--help`` lists them with the preset's values)."""
    argv = list(sys.argv[1:] if args is None else args)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", choices=sorted(presets), default=default)
    known, rest = pre.parse_known_args(argv)
    cfg = presets[known.preset]
    return tyro.cli(
        type(cfg),
        default=cfg,
        args=rest,
        description=description
        or f"preset: {known.preset} (choices: {', '.join(sorted(presets))})",
    )
