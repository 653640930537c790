"""Analysis of session files: isolation, estimation, intervals, reports (``docs/analysis.md``).

The analysis reads only the session file (:mod:`hapticlab.session`) and the shared physics
(:mod:`hapticlab.model`). The names below are exported lazily: importing the package, or
:mod:`hapticlab.analysis.choices` (the command line's choices), loads neither NumPy nor SciPy.
"""

from __future__ import annotations

from hapticlab.registry import lazy_exports

_EXPORTS = {
    "AnalysisConfig": "pipeline",
    "AnalysisResult": "pipeline",
    "analyze_session": "pipeline",
    "collect_warnings": "pipeline",
    "ISOLATION_METHODS": "choices",
    "MethodInfo": "choices",
    "method_info": "choices",
    "DEFAULT_METHOD": "choices",
    "FORCE_SOURCES": "choices",
    "STATIC_REFERENCES": "choices",
    "SOLVERS": "choices",
    "bootstrap_result": "bootstrap",
    "BootstrapIntervals": "bootstrap",
    "session_intervals": "reisolation",
    "bootstrap_reisolated": "reisolation",
    "write_report": "report",
    "AnalysisWarning": "plausibility",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
