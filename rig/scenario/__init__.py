"""Scripted HIL scenarios: the cable gripping task (paper Sec. 5) driven through the
operator API by a scripted operator, judged against the emulator's truth (`uw3hil run`).
The runner itself is `rig.scenario.run` (imported on demand: it pulls in the backend)."""

from .model import Scenario, ScenarioError, load_scenario

__all__ = ["Scenario", "ScenarioError", "load_scenario"]
