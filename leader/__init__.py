"""Phalanx leader process package."""
