"""Check a command's arguments with the program's own parser, and stop before it runs.

    python tests/argcheck.py -m MODULE ARGS...     (a module, as ``python -m MODULE``)
    python tests/argcheck.py SCRIPT.py ARGS...     (a script)

The program is run as ``__main__`` with ``argparse.ArgumentParser.parse_args`` replaced by one
that parses (exiting with argparse's status 2 and message if the arguments are wrong) and then
exits 0 with ``arguments accepted``, so that nothing after the parsing runs.  For the commands
the docs test does not run (hours-long studies, the testbed): it shows they still parse.
"""

from __future__ import annotations

import argparse
import runpy
import sys

_parse_args = argparse.ArgumentParser.parse_args


def parse_and_stop(self, args=None, namespace=None):
    """Parse as argparse does, then exit 0 (status 2 with argparse's message if wrong)."""
    _parse_args(self, args, namespace)
    print(f"arguments accepted by {self.prog}")
    raise SystemExit(0)


def main(argv: list[str]) -> None:
    if not argv:
        raise SystemExit(__doc__)
    argparse.ArgumentParser.parse_args = parse_and_stop
    if argv[0] == "-m":
        sys.argv = [argv[1], *argv[2:]]
        runpy.run_module(argv[1], run_name="__main__", alter_sys=True)
    else:
        sys.argv = list(argv)
        runpy.run_path(argv[0], run_name="__main__")
    raise SystemExit(f"{argv[0:2]} finished without parsing any arguments")


if __name__ == "__main__":
    main(sys.argv[1:])
