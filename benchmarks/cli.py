"""``sago bench ...``: one subcommand per benchmark module, each added by the module's own
``register(bench_sub)``. ``sago`` finds :func:`register` through the ``sago.commands`` entry point."""

from __future__ import annotations

from . import app, formats, render, scale, segment, segmenter


def register(sub) -> None:
    parser = sub.add_parser("bench", help="measure the speed of sago's parts")
    bench_sub = parser.add_subparsers(dest="bench_command", required=True)
    for module in (render, segmenter, segment, app, scale, formats):
        module.register(bench_sub)
