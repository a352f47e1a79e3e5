"""The assistance chain of paper Sec. 4: a target from the estimate (eqs. 5-6), a quintic
path to it, and the pre-motion check that runs the whole path through the IK first."""

from .check import CheckResult, check_path
from .plan import Plan, Target, make_plan, make_target

__all__ = ["CheckResult", "Plan", "Target", "check_path", "make_plan", "make_target"]
