"""Experiment wiring: worlds, episodes, replay."""
