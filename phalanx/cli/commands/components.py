"""``phalanx components``: the controllers, attacks, impairments and detectors installed, and where
each comes from (Phalanx's own entry points, a user's package, or a module:Class in a scenario)."""

from __future__ import annotations

import argparse
import json

from phalanx.core.components import KINDS, available, names


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("kind", nargs="?", choices=list(KINDS), help="only this kind")
    p.add_argument("--json", action="store_true", help="one JSON object: kind -> name -> {target, origin, ...}")


def _describe(kind: str, name: str) -> dict[str, str]:
    """Its target and origin, and (imported) its one-line summary; a broken one says why."""
    from phalanx.core.components import ComponentError, load

    e = available(kind)[name]
    row = {"target": e.target, "origin": e.origin, "summary": ""}
    base = _base(kind)
    if base is None:
        return row
    try:
        cls = load(kind, name, field=kind, base=base)
    except ComponentError as err:
        row["error"] = err.message
        return row
    row["summary"] = getattr(cls, "summary", "") or (cls.__doc__ or "").strip().split("\n")[0]
    params = getattr(cls, "Params", None)
    fields = [f for f in getattr(params, "model_fields", {}) if not (kind == "attacks" and f == "kind")]
    if fields:
        row["params"] = ", ".join(fields)
    return row


def _base(kind: str) -> type | None:
    if kind == "methods":
        from phalanx.core.method import Method

        return Method
    if kind == "impairments":
        from phalanx.core.network import Impairment

        return Impairment
    if kind == "attacks":
        from phalanx.core.attack import AttackComponent

        return AttackComponent
    if kind == "detectors":
        from phalanx.core.detector import Detector

        return Detector
    return None


def run(args: argparse.Namespace) -> int:
    kinds = [args.kind] if args.kind else list(KINDS)
    table = {k: {n: _describe(k, n) for n in names(k)} for k in kinds}
    if args.json:
        print(json.dumps(table, indent=2))
        return 0
    for k in kinds:
        print(f"{k}:")
        if not table[k]:
            print("  (none installed)")
        for n, row in table[k].items():
            extra = f"  params: {row['params']}" if row.get("params") else ""
            status = f"  BROKEN: {row['error']}" if row.get("error") else ""
            print(f"  {n:<18} {row['summary']}{extra}{status}")
            print(f"  {'':<18} {row['target']}  [{row['origin']}]")
    return 0
