"""Phalanx agents process package."""
