"""The shell: settings, the Zenoh node, clocks, one layer over :mod:`phalanx.core`; the process
packages (agents, leader, netem, adversary, dashboard, recorder, bridge) are thin loops over both,
and :mod:`phalanx.cli` (the command line, ``phalanx up``) sits over them.

Importing the shell sets one BLAS thread per process unless the user chose otherwise: a swarm
is a dozen processes doing small matrix products, and a multi-threaded OpenBLAS spinning its
threads on two shared cores made a 7x7 matrix exponential take 25 ms instead of 0.1 ms under load
(and Case 1's design 1.8 s instead of 0.05 s). It must happen before numpy is imported.

For the same reason it sizes Zenoh's runtime pools (app, acc, tx, rx, net) at one worker thread
each unless ``ZENOH_RUNTIME`` is set (empty: Zenoh's defaults; Zenoh reads it when its runtime starts, at the first
session). Measured with ``bench/raw_chain.py``, five pairs side by side on 2 cores: the raw
lockstep chain ran 1.02-1.38x (median 1.24x) the ticks/s it ran with Zenoh's defaults, and the
swarm at 100 Hz took ~15 % less CPU at the same deadline misses.
"""

import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

SMALL_ZENOH_RUNTIME = (
    "(app: (worker_threads: 1), acc: (worker_threads: 1), tx: (worker_threads: 1), "
    "rx: (worker_threads: 1), net: (worker_threads: 1))"
)
_os.environ.setdefault("ZENOH_RUNTIME", SMALL_ZENOH_RUNTIME)
if not _os.environ["ZENOH_RUNTIME"].strip():
    _os.environ["ZENOH_RUNTIME"] = "()"  # empty: Zenoh's own defaults (Zenoh panics on "")
