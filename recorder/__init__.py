"""Phalanx recorder process package."""
