"""Training: one loop (loop.py) and one objective per method (prior.py, didi.py)."""
