"""Scripted HIL scenarios: the cable gripping task (paper Sec. 5) driven through the
operator API by a scripted operator, judged against the emulator's truth (`uw3hil run`)."""

from .model import Scenario, ScenarioError, load_scenario
from .run import run_scenario

__all__ = ["Scenario", "ScenarioError", "load_scenario", "run_scenario"]
