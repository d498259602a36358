"""Broken components for tests/test_components.py: each fails in one way a user's might."""
