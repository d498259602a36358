"""Running one command: a module with ``configure(parser)`` and ``run(args) -> int``.

Both ways into a command go through here, so they answer alike: the ``phalanx`` command line
(:mod:`phalanx.cli.main`, which sits above the process packages and imports the one it runs), and
a process package's ``python -m <package>`` (its ``__main__`` calls ``exit_now("agent", node)``
with its own module: nothing in the shell imports a process package or the CLI).

A user's mistake prints one line ``phalanx: error: ...`` and exits with code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any, NoReturn, Protocol

from phalanx.core.errors import PhalanxError

DESCRIPTION = "Resilient formation tracking over Zenoh (Feng & Hu)."

# the help line of each command that also runs on its own (``python -m <package>``, the image's
# ``phalanx-zenoh-router``): its --help says it either way (the CLI's table takes it from here)
HELP: dict[str, str] = {
    "router": "a Zenoh router that starts realtime runs (epoch, --rate auto)",
    "agent": "run one follower process",
    "leader": "run one leader process",
    "netem": "run the network emulator",
    "adversary": "run the FDI adversary",
    "dashboard": "run the dashboard and REST API",
    "record": "record a run to MCAP",
    "foxglove": "serve a run live to Foxglove/Lichtblick (WebSocket, ws://127.0.0.1:8765)",
}


class CommandModule(Protocol):
    """What a command's module has (positional-only: a module names its parameter as it likes)."""

    def configure(self, parser: argparse.ArgumentParser, /) -> None: ...

    def run(self, args: argparse.Namespace, /) -> int: ...


def fail(msg: str) -> int:
    print(f"phalanx: error: {msg}", file=sys.stderr)
    return 2


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse exits 2 already; keep one line
        self.print_usage(sys.stderr)
        print(f"phalanx: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def new_parser() -> tuple[Parser, Any]:
    """The ``phalanx`` parser and its sub-parsers (add one per command with :func:`add_command`)."""
    parser = Parser(prog="phalanx", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    return parser, sub


def add_command(sub: Any, name: str, help_: str | None, module: CommandModule | None) -> argparse.ArgumentParser:
    """``name``'s sub-parser; with its ``module``, configured to run it."""
    p: argparse.ArgumentParser = sub.add_parser(name, help=help_, description=help_)
    if module is not None:
        module.configure(p)
        p.set_defaults(func=module.run)
    return p


def split_rest(argv: list[str]) -> tuple[list[str], list[str] | None]:
    """``-- CMD ARGS...`` (phalanx conformance): everything after the first ``--`` is the
    command's own, never parsed as Phalanx options."""
    if "--" in argv:
        cut = argv.index("--")
        return argv[:cut], argv[cut + 1 :]
    return argv, None


def dispatch(parser: argparse.ArgumentParser, argv: list[str], rest: list[str] | None) -> int:
    """Parse ``argv`` and run the command it names; a :class:`PhalanxError` is one line, exit 2."""
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if rest is not None:
        if not hasattr(args, "command_line"):
            return fail(f"'{args.command}' takes nothing after --")
        args.command_line = rest
    try:
        return int(args.func(args) or 0)
    except PhalanxError as err:
        return fail(str(err))
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


def run_one(name: str, module: CommandModule, argv: list[str]) -> int:
    """``phalanx <name> argv...`` with ``module`` as the command, as the command line runs it."""
    argv, rest = split_rest(argv)
    parser, sub = new_parser()
    add_command(sub, name, HELP.get(name), module)
    return dispatch(parser, [name, *argv], rest)


def exit_now(name: str, module: CommandModule) -> None:
    """Run ``phalanx <name> argv...`` (``module``: the command's own, handed over by the process
    package's ``__main__``) and leave with ``os._exit``.

    The session is closed and the output flushed by then; what is left is the interpreter's
    finalization, in which Zenoh's runtime takes seconds to wind down when the whole swarm stops
    at once (measured: ~4 s after atexit for nine processes SIGTERMed together). Skipping it keeps
    "exit 0 within 2 s of SIGTERM".
    """
    try:
        rc = run_one(name, module, sys.argv[1:])
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(int(rc or 0))
