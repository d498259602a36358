"""The pure core: scenario, graphs, schedule, design and certificate, dynamics, simulator,
attacks, wire schemas, metrics and the MCAP reader/writer. It imports no Zenoh, HTTP,
subprocess, signal, socket, clock or environment, and no process package (checked by
``lint-imports``; see ``[tool.importlinter]`` in pyproject.toml).
"""
