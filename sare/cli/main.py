"""The ``sare`` command line. Each sub-command lives in its own ``sare.cli.*_cmd`` module that
exposes ``add_parser(subparsers)``; plugins add more through the ``register_commands`` hook.

Every :class:`sare.errors.SareError`, argument error and file-system error (an unwritable or
missing path) becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

from sare import __version__
from sare.errors import SareError
from sare.plugins import Plugins, load_plugins

COMMAND_MODULES: tuple[str, ...] = (
    "sare.cli.plugins_cmd",
    "sare.cli.run_cmd",
    "sare.cli.data_cmd",
    "sare.cli.score_cmd",
    "sare.cli.assemble_cmd",
    "sare.cli.report_cmd",
)


class _Parser(argparse.ArgumentParser):
    """An argument error is one line (a :class:`SareError`), not usage text plus the error; sub-command
    parsers inherit the class."""

    def error(self, message: str) -> NoReturn:
        raise SareError(f"{self.prog}: {message} (see `{self.prog} --help`)")


def plugin_options() -> argparse.ArgumentParser:
    """The options that choose the plugin set: parsed first (they decide which commands exist),
    then again as a parent of the full parser, so ``--help`` lists them."""
    options = _Parser(prog="sare", add_help=False, allow_abbrev=False)
    options.add_argument("--plugins-dir", default=None, help="also load every *.py plugin file in this directory")
    return options


def build_parser(plugins: Plugins) -> argparse.ArgumentParser:
    """The full parser: the built-in commands and those ``plugins`` add (``register_commands``)."""
    parser = _Parser(prog="sare", description="Structure-aware 3D fragment reassembly.", parents=[plugin_options()])
    parser.add_argument("--version", action="version", version=f"sare {__version__}")
    parser.set_defaults(plugins=plugins)  # every command gets the plugin set as ``args.plugins``
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # command not shipped in this build
                continue
            raise
        module.add_parser(sub)
    plugins.manager.hook.register_commands(subparsers=sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        known, _ = plugin_options().parse_known_args(argv)
        parser = build_parser(load_plugins(known.plugins_dir))
        args, extra = parser.parse_known_args(argv)
        if extra:  # recipe overrides after a flag (`sare run R --jobs 1 train.max_steps=5`)
            if not getattr(args, "takes_overrides", False) or any(item.startswith("-") or "=" not in item for item in extra):
                parser.error(f"unrecognized arguments: {' '.join(extra)}")
            args.overrides = [*args.overrides, *extra]
        if not getattr(args, "func", None):
            parser.print_help()
            return 0
        return int(args.func(args) or 0)
    except SareError as exc:
        print(f"sare: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path the checks before the work could not foresee (disk full, races)
        where = f" {exc.filename}" if exc.filename else ""
        print(f"sare: error: cannot access{where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sare: interrupted; rerun the same command to resume.", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
