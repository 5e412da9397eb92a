"""Observation-completeness statistics: per-agent and per-scenario tables, distributions, plots, reports.

- :mod:`rmpdata.stats.completeness`: per-agent figures (observed fraction, gaps, first/last observed step,
  future) and per-scenario figures, from any dataset or split;
- :mod:`rmpdata.stats.distributions`: summaries, fixed-bin histograms, first-observed-step and gap-length
  distributions grouped by dataset, source, split, object type, agent group or selection;
- :mod:`rmpdata.stats.report`: :func:`make_report` (the ``rmpdata stats`` command) writing tables, plots,
  report.md and report.html.
"""

from rmpdata.dataset.schema import AGENT_GROUPS
from rmpdata.stats.completeness import (
    AGENT_COMPLETENESS_SCHEMA,
    SCENARIO_COMPLETENESS_SCHEMA,
    agent_completeness,
    iter_dataset_completeness,
    scenario_completeness,
)
from rmpdata.stats.distributions import (
    GROUP_COLUMNS,
    OBSERVED_FRACTION_BINS,
    FractionBins,
    completeness_summaries,
    completeness_summary,
    first_observed_step_distribution,
    gap_length_distribution,
    observed_fraction_histogram,
)
from rmpdata.stats.report import ReportConfig, ReportSummary, make_report

__all__ = [
    "AGENT_COMPLETENESS_SCHEMA",
    "AGENT_GROUPS",
    "GROUP_COLUMNS",
    "OBSERVED_FRACTION_BINS",
    "SCENARIO_COMPLETENESS_SCHEMA",
    "FractionBins",
    "ReportConfig",
    "ReportSummary",
    "agent_completeness",
    "completeness_summaries",
    "completeness_summary",
    "first_observed_step_distribution",
    "gap_length_distribution",
    "iter_dataset_completeness",
    "make_report",
    "observed_fraction_histogram",
    "scenario_completeness",
]
