"""The Python API: load a skill library and act with it in raw units (the names live in
``didi_cli.skills``; this module keeps the import path scripts use)."""

from didi_cli.skills import Behaviour, Controller, Skills, load_skills, open_behaviour

__all__ = ["Behaviour", "Controller", "Skills", "load_skills", "open_behaviour"]
