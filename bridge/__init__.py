"""Phalanx Foxglove bridge process package (``phalanx foxglove``): a run's scene, events and
metrics served live over Foxglove's WebSocket protocol (named ``bridge``: ``foxglove`` is the SDK's)."""
