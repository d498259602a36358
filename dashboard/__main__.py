"""``python -m dashboard SCENARIO [--run ID] [--host H] [--port P] ...`` (what ``phalanx up`` starts)."""

from __future__ import annotations

import argparse
import sys

from dashboard.app import configure, run
from phalanx.core.errors import PhalanxError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m dashboard", description="Phalanx live dashboard and REST control")
    configure(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except PhalanxError as err:
        print(f"dashboard: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
