"""Environments shipped with tas-sb3, registered with gymnasium on ``import tas_sb3``."""
