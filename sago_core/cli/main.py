"""``sago`` entry point: each module below adds its own subcommands with ``register(subparsers)``; so
does each installed ``sago.commands`` entry point (the app's ``serve`` and the benchmarks' ``bench``,
from pyproject.toml), which the library does not name: they depend on it, not it on them."""

from __future__ import annotations

import argparse
import importlib
import sys
from importlib.metadata import entry_points

from ..errors import SagoError

# The library's own commands: scene (info, render, convert), segment, eval, models, project, clean.
_COMMAND_MODULES = (
    "sago_core.cli.scene_cmds",
    "sago_core.cli.segment_cmds",
    "sago_core.cli.eval_cmds",
    "sago_core.cli.models_cmds",
    "sago_core.cli.project_cmds",
    "sago_core.cli.clean_cmds",
)
ENTRY_POINTS = "sago.commands"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sago", description="Segment Any Gaussians Online")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    for ep in sorted(entry_points(group=ENTRY_POINTS), key=lambda ep: ep.name):
        ep.load()(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except SagoError as e:
        print(f"sago: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
