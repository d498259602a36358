"""The builtin commands of ``phalanx``; each module has ``configure(parser)`` and ``run(args) -> int``."""
