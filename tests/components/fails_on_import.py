"""A component module that raises while it is imported."""

raise RuntimeError("this module is broken on purpose")
