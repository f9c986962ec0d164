"""The ``granflow`` command: thin argument parsing that calls the packages.

Each subcommand is one ``_add_<name>(subparsers)`` function that declares its arguments
and sets ``func`` to a ``_run_<name>(args)`` that imports its package lazily (so
``granflow --help`` never pays for numba compilation).
"""

from __future__ import annotations

import argparse
import logging
import sys

from compare.field import granflow_version


def show_progress(args) -> bool:
    """Progress bars only on a terminal and only when not asked to be quiet."""
    return not getattr(args, "quiet", False) and sys.stderr.isatty()


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bars or info messages")
    p.add_argument("--verbose", "-v", action="store_true", help="debug logging")


# ---- subcommands (each owned by its package's issue; keep them thin) --------------------

# @@SUBCOMMANDS@@


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="granflow",
        description="Granular impact: PIV of high-speed video and 2D DEM, compared on one grid.",
    )
    parser.add_argument("--version", action="version", version=f"granflow {granflow_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, add in sorted(globals().items()):
        if name.startswith("_add_") and callable(add):
            add(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, ImportError, RuntimeError) as exc:
        # Library errors already say what to fix; show them without a traceback.
        if args.verbose:
            raise
        print(f"granflow {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"granflow {args.command}: interrupted; finished work is on disk (use --resume).", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
