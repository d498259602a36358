"""The ``phalanx`` command line: one table of commands, each a module with ``configure(parser)``
and ``run(args) -> int``, imported only when its command runs (so ``phalanx design`` never loads
Zenoh, and ``phalanx agent`` never loads the design stack).

This package sits above the process packages (the ``lint-imports`` layers): :func:`load` imports
a command's module with an ordinary ``import`` statement, which the layers contract sees.
Running a module (the one-line errors, exit code 2) is :mod:`phalanx.shell.command`'s, shared
with ``python -m <package>``.
"""

from __future__ import annotations

import argparse
import sys

from phalanx.shell.command import HELP, CommandModule, add_command, dispatch, fail, new_parser, split_rest

# name -> (its module, which load() imports; help); the process commands live in their packages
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
    "router": ("phalanx.cli.commands.router", HELP["router"]),
    "agent": ("agents.node", HELP["agent"]),
    "leader": ("leader.node", HELP["leader"]),
    "netem": ("netem.node", HELP["netem"]),
    "adversary": ("adversary.node", HELP["adversary"]),
    "dashboard": ("dashboard.app", HELP["dashboard"]),
    "record": ("recorder.node", HELP["record"]),
    "foxglove": ("bridge.node", HELP["foxglove"]),
    "replay": ("recorder.replay", "replay an MCAP recording onto Zenoh"),
    "report": ("recorder.report", "figures and JSON from an MCAP recording"),
    "recover": ("recorder.recover", "salvage a torn MCAP recording"),
}


def load(name: str) -> CommandModule:
    """The module of command ``name`` (``COMMANDS[name][0]``), imported now and only now."""
    match name:
        case "design":
            from phalanx.cli.commands import design

            return design
        case "simulate":
            from phalanx.cli.commands import simulate

            return simulate
        case "sweep":
            from phalanx.cli.commands import sweep

            return sweep
        case "sweep-report":
            from phalanx.cli.commands import sweep_report

            return sweep_report
        case "schema":
            from phalanx.cli.commands import schema

            return schema
        case "conformance":
            from phalanx.cli.commands import conformance

            return conformance
        case "protocol":
            from phalanx.cli.commands import protocol

            return protocol
        case "components":
            from phalanx.cli.commands import components

            return components
        case "presets":
            from phalanx.cli.commands import presets

            return presets
        case "certs":
            from phalanx.cli.commands import certs

            return certs
        case "up":
            from phalanx.cli import up

            return up
        case "router":
            from phalanx.cli.commands import router

            return router
        case "agent":
            from agents import node as agent

            return agent
        case "leader":
            from leader import node as leader

            return leader
        case "netem":
            from netem import node as netem

            return netem
        case "adversary":
            from adversary import node as adversary

            return adversary
        case "dashboard":
            from dashboard import app

            return app
        case "record":
            from recorder import node as record

            return record
        case "foxglove":
            from bridge import node as foxglove

            return foxglove
        case "replay":
            from recorder import replay

            return replay
        case "report":
            from recorder import report

            return report
        case "recover":
            from recorder import recover

            return recover
    raise KeyError(name)


def _not_in_build(err: ImportError, module: str) -> bool:
    """Whether ``err`` says this build lacks ``module`` or its package (not a dependency of it):
    ``from agents import node`` without agents/node.py is "cannot import name 'node' from 'agents'"."""
    if isinstance(err, ModuleNotFoundError):
        return bool(err.name) and (err.name == module or module.startswith(f"{err.name}."))
    package, _, leaf = module.rpartition(".")
    return err.name == package and f"cannot import name '{leaf}'" in str(err)


def build_parser(command: str | None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (the others show their help line)."""
    parser, sub = new_parser()
    for name, (module, help_) in COMMANDS.items():
        if name != command:
            add_command(sub, name, help_, None)
            continue
        try:
            mod = load(name)
        except ImportError as err:
            if _not_in_build(err, module):
                p = add_command(sub, name, help_, None)
                p.set_defaults(func=lambda a, n=name: fail(f"'{n}' is not available in this build"))
                continue
            raise
        add_command(sub, name, help_, mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv, rest = split_rest(list(sys.argv[1:] if argv is None else argv))
    command = next((a for a in argv if not a.startswith("-")), None)
    return dispatch(build_parser(command), argv, rest)


if __name__ == "__main__":
    raise SystemExit(main())
