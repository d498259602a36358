#!/usr/bin/env python3
"""``phalanx-zenoh-router``: ``phalanx router`` under the name the image and compose use
(see :mod:`phalanx.cli.commands.router`)."""

import sys

from phalanx.cli.commands import router
from phalanx.shell.command import exit_now

if __name__ == "__main__":
    sys.argv[0] = "phalanx-zenoh-router"
    exit_now("router", router)
