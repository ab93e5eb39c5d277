"""Scenarios, the in-process closed loop, metrics, figures and recordings."""
