#!/usr/bin/env python3
"""Container healthcheck: healthy while the process's heartbeat file is fresh.

Every Phalanx process started with ``--heartbeat FILE`` touches FILE every second; this exits 0
when FILE (``$PHALANX_HEARTBEAT_FILE``, or argv[1]) was modified less than
``$PHALANX_HEARTBEAT_MAX_AGE`` seconds ago (default 5), 1 otherwise.
"""

import os
import sys
import time

path = sys.argv[1] if len(sys.argv) > 1 else os.environ.get("PHALANX_HEARTBEAT_FILE", "/tmp/phalanx.heartbeat")
max_age = float(os.environ.get("PHALANX_HEARTBEAT_MAX_AGE", "5"))
try:
    age = time.time() - os.stat(path).st_mtime
except OSError as err:
    print(f"unhealthy: no heartbeat file {path} ({err.strerror})")
    sys.exit(1)
if age > max_age:
    print(f"unhealthy: heartbeat {path} is {age:.1f} s old (> {max_age:g} s)")
    sys.exit(1)
print(f"healthy: heartbeat {age:.1f} s old")
