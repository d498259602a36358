"""``phalanx schema``: the scenario JSON Schema."""

from __future__ import annotations

import argparse
import json


def configure(p: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    from phalanx.core.scenario import scenario_json_schema

    print(json.dumps(scenario_json_schema(), indent=2))
    return 0
