"""Phalanx adversary process package."""
