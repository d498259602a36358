"""The shell: settings, the Zenoh node, clocks, ``phalanx up`` and the CLI, one layer over
:mod:`phalanx.core`; the process packages (agents, leader, netem, adversary, dashboard,
recorder) are thin loops over both.

Importing the shell sets one BLAS thread per process unless the user chose otherwise: a swarm
is a dozen processes doing small matrix products, and a multi-threaded OpenBLAS spinning its
threads on two shared cores made a 7x7 matrix exponential take 25 ms instead of 0.1 ms under load
(and Case 1's design 1.8 s instead of 0.05 s). It must happen before numpy is imported.
"""

import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
