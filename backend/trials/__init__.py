"""Trials: runs of the paper's cable gripping task (Sec. 5), timed from the switch events,
stored in SQLite and summarised as Table 3 (mean step times by mode, reduction, paired
t-test) and Figure 12 (box plots). See docs/trials.md.

Plotting (matplotlib) lives in `backend.trials.plots` and is not imported here: only the
report needs it, and the backend starts without loading it.
"""

from .recorder import NoTrial, TrialRecorder, TrialRunning
from .stats import StepRow, Table3, format_table3, table3
from .store import MODES, SOURCES, STATUSES, STEPS, Trial, TrialError, TrialStore, validate_trial

__all__ = [
    "MODES",
    "SOURCES",
    "STATUSES",
    "STEPS",
    "NoTrial",
    "StepRow",
    "Table3",
    "Trial",
    "TrialError",
    "TrialRecorder",
    "TrialRunning",
    "TrialStore",
    "format_table3",
    "table3",
    "validate_trial",
]
