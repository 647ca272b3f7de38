"""The live session: the closed loop in real time, driven by hand in the browser (docs/live.md)."""
