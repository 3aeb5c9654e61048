"""What acts, and how it is rebuilt from an artifact: ``Behaviour`` (plan and act in raw
units), ``Controller`` (closed-loop execution), ``Skills`` (the distilled policy), the
Diffuser planner, and the loaders that turn prior and skills artifacts back into modules."""

from didi_cli.skills.behaviour import Behaviour, Skills
from didi_cli.skills.controller import Controller
from didi_cli.skills.load import load_planner, load_skill_library, load_skills, open_behaviour

__all__ = [
    "Behaviour",
    "Controller",
    "Skills",
    "load_planner",
    "load_skill_library",
    "load_skills",
    "open_behaviour",
]
