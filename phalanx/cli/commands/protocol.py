"""``phalanx protocol --out DIR``: the protocol as files (message schemas, key table, the input
policy's table of cases, versions), for an implementation in another language (docs/protocol.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phalanx.core.errors import PhalanxError
from phalanx.core.wire import PROTOCOL_VERSION


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="write the files here (created if missing)")


def run(args: argparse.Namespace) -> int:
    from phalanx.core.protocol import protocol_files

    out = Path(args.out)
    try:
        for rel, data in protocol_files().items():
            f = out / rel
            f.parent.mkdir(parents=True, exist_ok=True)
            f.write_bytes(data)
    except OSError as err:
        raise PhalanxError(f"--out {out}: {err.strerror or err}") from None
    print(f"wrote the protocol (version {PROTOCOL_VERSION}) to {out}", file=sys.stderr)
    return 0
