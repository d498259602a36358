"""``phalanx sweep-report DIR``: the figures and the one-page summary of a sweep's results.

Reads ``DIR/results.parquet`` (written by ``phalanx sweep``) and ``DIR/plan.json`` (which columns
are parameters), writes the figures of :mod:`phalanx.core.sweep_plots` into ``DIR/plots`` (or
``--out``) and prints the summary.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from phalanx.core.errors import PhalanxError


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="a sweep's results directory (phalanx sweep --out DIR)")
    p.add_argument("--out", default=None, metavar="DIR", help="where the figures go (default: DIR/plots)")
    p.add_argument("--quiet", action="store_true", help="do not print the summary")


def read_results(root: Path) -> tuple[list[dict[str, Any]], list[str], str]:
    """(rows, parameter names, sweep name) of a finished sweep."""
    pq_path, plan_path = root / "results.parquet", root / "plan.json"
    if not root.is_dir():
        raise PhalanxError(f"{root}: no such directory")
    if not pq_path.exists() or not plan_path.exists():
        raise PhalanxError(f"{root}: no results.parquet/plan.json here (run `phalanx sweep ... --out {root}` first)")
    import pyarrow.parquet as pq

    try:
        plan = json.loads(plan_path.read_text())
        rows = pq.read_table(pq_path).to_pylist()
    except (OSError, ValueError) as err:
        raise PhalanxError(f"{root}: cannot read the results ({err.__class__.__name__}: {err})") from None
    params = list(plan.get("params", []))
    for r in rows:  # parameters stored as JSON text (mixed types) come back as values
        for p in params:
            v = r.get(p)
            if isinstance(v, str) and v[:1] in "[{":
                try:
                    r[p] = json.loads(v)
                except ValueError:
                    pass
        for k, v in r.items():
            if isinstance(v, float) and math.isnan(v) and k in ("E_final", "E_max"):
                r[k] = math.nan
    return rows, params, str(plan.get("name", root.name))


def report(root: Path, out: Path | None = None, *, quiet: bool = False) -> list[Path]:
    from phalanx.core.sweep_plots import summary, sweep_figures

    root = Path(root)
    rows, params, name = read_results(root)
    if not rows:
        raise PhalanxError(f"{root}: the results table is empty")
    outdir = Path(out) if out is not None else root / "plots"
    files = sweep_figures(rows, params, outdir, name=name)
    if not quiet:
        lines, table = summary(rows, params, name)
        print("\n".join(lines))
        if table:
            print(f"diverged ({len(table)}):")
            for t in table[:10]:
                print(f"  [{t[0]}] {t[1]}: E(T) = {t[2]} ({t[3]}): {t[4]}")
            if len(table) > 10:
                print(f"  ... and {len(table) - 10} more in {outdir / 'summary.md'}")
        print(f"wrote {len(files)} files to {outdir}", file=sys.stderr)
    return files


def run(args: argparse.Namespace) -> int:
    report(Path(args.dir), Path(args.out) if args.out else None, quiet=args.quiet)
    return 0
