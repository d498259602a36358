"""The built-in network impairments, each a :class:`phalanx.core.network.Impairment` component in a
module of its own and registered by entry point (``phalanx.impairments``) in Phalanx's
pyproject.toml, exactly as a user's package registers its own:

- :mod:`~phalanx.core.impairments.bernoulli` — every state lost with probability p, independently;
- :mod:`~phalanx.core.impairments.gilbert_elliott` — bursts: a two-state Markov chain per link;
- :mod:`~phalanx.core.impairments.delay` — a fixed delay plus a uniform jitter, in whole ticks;
- :mod:`~phalanx.core.impairments.partition` — groups whose cross links are cut for a while.

netem runs them in lockstep and realtime (its run-time commands build the same components), and
``phalanx simulate`` runs them in its per-tick stepper (:class:`phalanx.core.network.NeighbourSums`).
"""
