"""The shared core every package may import: files written atomically (and, as the house grows, typed
configuration, errors, trajectories, geodesy and strict JSON)."""
