"""``phalanx presets``: the shipped scenario presets."""

from __future__ import annotations

import argparse


def configure(p: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    from phalanx.core.scenario import load_scenario, preset_names

    for name in preset_names():
        sc = load_scenario(name)
        print(f"{name:<16} {sc.description.strip()[:100]}")
    return 0
