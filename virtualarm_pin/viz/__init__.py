"""Viewing: Meshcat replays and server, matplotlib figures."""
