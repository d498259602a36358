"""The built-in detectors, registered by Phalanx's own entry points (``phalanx.detectors``) and
written against the public API (:mod:`phalanx.core.detector`) exactly as a user's would be."""
