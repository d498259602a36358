"""Domain errors of the core.

Every error a user can cause names the offending item (a field path, an agent, a graph) so the
CLI can print it as one line and exit with code 2. All subclass :class:`ValueError`.
"""

from __future__ import annotations


class PhalanxError(ValueError):
    """Base class of every user-facing error of Phalanx."""


class ScenarioError(PhalanxError):
    """A scenario that cannot be read or does not validate.

    Parameters
    ----------
    path
        The field path, e.g. ``followers[3].A``; empty for file-level problems.
    message
        What is wrong, e.g. ``expected 3x3, got 3x2``.
    source
        The file or preset the scenario came from, when known.
    """

    def __init__(self, path: str, message: str, source: str | None = None):
        self.path = path
        self.message = message
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{path}: {message}" if path else f"{where}{message}")


class AssumptionError(PhalanxError):
    """A standing assumption of the paper is violated (the controller cannot be built)."""


class DesignError(PhalanxError):
    """A gain design step failed (an unsolvable equation, an infeasible placement)."""
