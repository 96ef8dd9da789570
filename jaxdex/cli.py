"""Command-line interface: ``jaxdex <command> ...``.

Each subcommand lives in its own module that defines ``register(subparsers)``;
the module sets ``func`` (``args -> int``) as the parser default. A UserError
becomes one line on stderr and exit status 2; other failures exit 1.
"""

from __future__ import annotations

import argparse
import importlib
import math
import sys
from collections.abc import Sequence

from jaxdex.errors import UserError
from jaxdex.jaxsetup import use_host_devices

# command name -> module defining register(subparsers)
COMMANDS: dict[str, str] = {
    "plan": "jaxdex.cmd_plan",
    "msrs": "jaxdex.cmd_msrs",
    "check": "jaxdex.cmd_check",
    "sweep": "jaxdex.cmd_sweep",
    "plot": "jaxdex.cmd_plot",
    "tune": "jaxdex.cmd_tune",
    "figs": "jaxdex.cmd_figs",
}


class OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _number(text: str, kind: type, ok, expected: str):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
    if not ok(value):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _number(text, int, lambda v: v >= 1, "a positive integer")


def nonneg_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _number(text, int, lambda v: v >= 0, "an integer >= 0")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    return _number(text, float, lambda v: v > 0 and math.isfinite(v), "a positive number")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="jaxdex", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    for module in COMMANDS.values():
        importlib.import_module(module).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    use_host_devices()  # one CPU device per core (before JAX starts): sharded chains
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        sys.stderr.write(f"jaxdex {args.command}: error: {str(exc).splitlines()[0]}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"jaxdex {args.command}: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
