"""Phalanx: resilient formation tracking of heterogeneous swarms (Feng & Hu) as real processes.

The ``phalanx`` package is the pure core: scenario schema, gain design and the paper's
conditions, per-agent step functions, the reference simulator, and the wire schemas. It reads no
clock and opens no socket; the process packages (agents, leader, netem, adversary, dashboard,
recorder) are thin shells over it.
"""

__version__ = "0.1.0"
