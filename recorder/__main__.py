"""``python -m recorder OUT.mcap --run ID [--connect EP] [--listen EP] [--heartbeat FILE] [--scenario S]``."""

from __future__ import annotations

import argparse
import sys

from phalanx.core.errors import PhalanxError
from recorder import node


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m recorder", description="record a Phalanx run to MCAP")
    node.configure(parser)
    args = parser.parse_args(argv)
    try:
        return node.run(args)
    except PhalanxError as err:
        print(f"recorder: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
