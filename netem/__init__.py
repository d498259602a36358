"""Phalanx netem process package."""
