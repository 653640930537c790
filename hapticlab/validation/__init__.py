"""The paper's validation study (sections 2.3.2, 3.1-3.2): ``hapticlab validate``."""

from hapticlab.validation.configurations import CONFIGURATIONS, Configuration, select
from hapticlab.validation.report import format_table_1a, write_study_report
from hapticlab.validation.study import StudyError, plan, run_study
from hapticlab.validation.tables import StudySummary, summarise

__all__ = [
    "CONFIGURATIONS",
    "Configuration",
    "StudyError",
    "StudySummary",
    "format_table_1a",
    "plan",
    "run_study",
    "select",
    "summarise",
    "write_study_report",
]
