"""``phalanx schema``: the scenario JSON Schema."""

from __future__ import annotations

import argparse
import json

from phalanx.core.scenario import METHODS


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--installed",
        action="store_true",
        help="with the parameter models of every installed method, attack and impairment (default: the built-ins, "
        "as docs/scenario.schema.json)",
    )


def run(args: argparse.Namespace) -> int:
    from phalanx.core.method import scenario_schema

    print(json.dumps(scenario_schema(None if args.installed else list(METHODS)), indent=2))
    return 0
