"""The shell: settings, the Zenoh node, clocks, ``phalanx up`` and the CLI, one layer over
:mod:`phalanx.core`; the process packages (agents, leader, netem, adversary, dashboard,
recorder) are thin loops over both.
"""
