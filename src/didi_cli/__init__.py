"""didi: diverse, controllable skills from label-free offline behaviour data."""

__version__ = "0.1.0"
