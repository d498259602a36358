"""The built-in controllers, each a :class:`phalanx.core.method.Method` component in a module of
its own and registered by entry point (``phalanx.methods``) in Phalanx's pyproject.toml, exactly as
a user's package registers its own:

- :mod:`~phalanx.core.methods.resilient` — the default: the paper's architecture with an attack
  estimator that carries an internal model of the attack (MATH.md §4);
- :mod:`~phalanx.core.methods.paper` — the paper's adaptive compensation, as printed (nonlinear);
- :mod:`~phalanx.core.methods.no_compensation` — the paper's observer and attack estimator, f^a = 0;
- :mod:`~phalanx.core.methods.standard` — a plain Luenberger observer, no attack estimate.

All four share the observer-based formation law of :mod:`~phalanx.core.methods.observer`.
"""
