"""Phalanx: resilient formation tracking of heterogeneous swarms (Feng & Hu) as real processes.

Three layers, each importing only the ones below it (``lint-imports`` checks it):

- :mod:`phalanx.core` — pure: scenario schema, graphs and schedule, gain design and the
  certificate, per-agent step functions, the reference simulator, attacks, wire schemas, metrics,
  the MCAP reader/writer. No Zenoh, HTTP, processes, clocks or environment.
- :mod:`phalanx.shell` — settings, the Zenoh node, clocks, ``phalanx up`` and the CLI.
- the process packages ``agents``, ``leader``, ``netem``, ``adversary``, ``dashboard``,
  ``recorder``: each a thin loop over the two.
"""

__version__ = "0.1.0"
