"""Phalanx dashboard process package."""
