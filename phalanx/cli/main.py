"""The ``phalanx`` command line: one table of commands, each a module with ``configure(parser)``
and ``run(args) -> int``, imported only when its command runs (so ``phalanx design`` never loads
Zenoh, and ``phalanx agent`` never loads the design stack).

A user's mistake prints one line ``phalanx: error: ...`` and exits with code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import NoReturn

from phalanx.core.errors import PhalanxError

# name -> (module, help); the process commands live in their packages
COMMANDS: dict[str, tuple[str, str]] = {
    "design": ("phalanx.cli.commands.design", "design gains and check the paper's conditions"),
    "simulate": ("phalanx.cli.commands.simulate", "run the reference simulator"),
    "sweep": ("phalanx.cli.commands.sweep", "run a campaign of simulations (local pool or Ray), resumable"),
    "sweep-report": ("phalanx.cli.commands.sweep_report", "figures and a summary of a sweep's results"),
    "schema": ("phalanx.cli.commands.schema", "print the scenario JSON Schema (with the installed components)"),
    "conformance": (
        "phalanx.cli.commands.conformance",
        "check a program in an agent's place against the reference, tick by tick",
    ),
    "protocol": (
        "phalanx.cli.commands.protocol",
        "write the protocol as files (schemas, keys, policy cases) for other languages",
    ),
    "components": (
        "phalanx.cli.commands.components",
        "list the installed controllers, attacks, impairments, detectors",
    ),
    "presets": ("phalanx.cli.commands.presets", "list the shipped scenario presets"),
    "certs": ("phalanx.cli.commands.certs", "a local CA and one key pair per process identity, for --secure DIR"),
    "up": ("phalanx.cli.up", "start the whole swarm as processes over Zenoh"),
    "router": ("phalanx.cli.commands.router", "a Zenoh router that starts realtime runs (epoch, --rate auto)"),
    "agent": ("agents.node", "run one follower process"),
    "leader": ("leader.node", "run one leader process"),
    "netem": ("netem.node", "run the network emulator"),
    "adversary": ("adversary.node", "run the FDI adversary"),
    "dashboard": ("dashboard.app", "run the dashboard and REST API"),
    "record": ("recorder.node", "record a run to MCAP"),
    "foxglove": ("bridge.node", "serve a run live to Foxglove/Lichtblick (WebSocket, ws://127.0.0.1:8765)"),
    "replay": ("recorder.replay", "replay an MCAP recording onto Zenoh"),
    "report": ("recorder.report", "figures and JSON from an MCAP recording"),
    "recover": ("recorder.recover", "salvage a torn MCAP recording"),
}


def fail(msg: str) -> int:
    print(f"phalanx: error: {msg}", file=sys.stderr)
    return 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse exits 2 already; keep one line
        self.print_usage(sys.stderr)
        print(f"phalanx: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser(command: str | None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (the others show their help line)."""
    parser = _Parser(prog="phalanx", description="Resilient formation tracking over Zenoh (Feng & Hu).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module, help_) in COMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name != command:
            continue
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name and (err.name == module or module.startswith(err.name + ".")):
                p.set_defaults(func=lambda a, n=name: fail(f"'{n}' is not available in this build"))
                continue
            raise
        mod.configure(p)
        p.set_defaults(func=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # `-- CMD ARGS...` (phalanx conformance): everything after the first -- is the command's own,
    # never parsed as Phalanx options
    rest: list[str] | None = None
    if "--" in argv:
        cut = argv.index("--")
        argv, rest = argv[:cut], argv[cut + 1 :]
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if rest is not None:
        if not hasattr(args, "command_line"):
            return fail(f"'{command}' takes nothing after --")
        args.command_line = rest
    try:
        return int(args.func(args) or 0)
    except PhalanxError as err:
        return fail(str(err))
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
