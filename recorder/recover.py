"""``phalanx recover IN OUT``: salvage every complete chunk of a torn MCAP recording.

A recorder killed with SIGKILL leaves a file without summary or footer (and its open chunk lost);
the stock reader refuses it. This copies every complete record into a new, finished file with the
per-key counts recomputed (see :func:`phalanx.core.mcapio.salvage`). Pure file I/O: no Zenoh.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from phalanx.core import mcapio


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="the torn MCAP file")
    parser.add_argument("output", help="the recovered MCAP file to write")


def run(args: argparse.Namespace) -> int:
    src, dst = Path(args.input), Path(args.output)
    if not src.is_file():
        raise mcapio.RecordingError(f"{src}: no such file")
    if src.resolve() == dst.resolve():
        raise mcapio.RecordingError("the output must differ from the input")
    if src.stat().st_size < 8:
        raise mcapio.RecordingError(f"{src}: {src.stat().st_size} bytes, not even an MCAP header (nothing to recover)")
    with open(src, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise mcapio.RecordingError(f"{src}: not an MCAP file (bad magic)")
    res = mcapio.salvage(src, dst)
    span = (res.end_ns - res.start_ns) / 1e9 if res.messages else 0.0
    state = f"torn ({res.error})" if res.torn else "complete"
    print(
        f"recover: {src} was {state}; wrote {res.messages} messages on {res.channels} channels "
        f"spanning {span:.3f} s, {res.attachments} attachments, {res.metadata} metadata records to {dst}",
        file=sys.stderr,
    )
    return 0
