"""Offline analysis of recorded runs: verify, replay, plot."""
