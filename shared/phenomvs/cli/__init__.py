"""The ``phenomvs`` command line.

Each module of this package is one group of commands: it defines ``register(commands)``, which
adds its sub-parsers to the ``argparse`` sub-parser action ``commands`` and sets ``run`` on each
to the function that executes it (``run(args) -> exit status``). Adding a command is adding a
module; nothing here lists them.

Bad input ends in a one-line ``phenomvs: error: ...`` and exit status 1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

from phenomvs import __version__
from phenomvs.errors import PhenoMVSError


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except PhenoMVSError as exc:
        print(f"phenomvs: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        sys.stdout = open(os.devnull, "w")
        return 0
    except OSError as exc:  # cannot write --out, a folder where a file should be ...
        print(f"phenomvs: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    except ImportError as exc:
        if "libusb" not in str(exc):
            raise
        print("phenomvs: error: Open3D needs the system library libusb-1.0 "
              "(Debian/Ubuntu: apt-get install libusb-1.0-0)", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("phenomvs: interrupted", file=sys.stderr)
        return 130


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="phenomvs",
                                     description="3D plant phenotyping from point clouds and photos.")
    parser.add_argument("--version", action="version", version=f"phenomvs {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in command_modules():
        module.register(commands)
    return parser


def command_modules() -> list:
    """The command modules of this package, by name (their commands are listed in this order)."""
    modules = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda info: info.name):
        if info.name.startswith("_") or info.name == "args":
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(module, "register"):
            modules.append(module)
    return modules


if __name__ == "__main__":
    sys.exit(main())
