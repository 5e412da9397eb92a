"""What :func:`rmpdata.stats.report.make_report` is asked for and what it returns.

:class:`ReportConfig` (what to write), :class:`DatasetFigures` (one measured dataset's headline figures)
and :class:`ReportSummary` (where the report went, with those figures).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from rmpdata.errors import RmpdataError
from rmpdata.storage import AnyPath


@dataclass(frozen=True)
class ReportConfig:
    """What :func:`make_report` writes.

    Attributes:
        plots: draw PNG plots (needs matplotlib; without it the report says so and has tables only).
        agent_csv: also write the per-agent table as CSV (it has one row per agent; Parquet is always written).
        max_report_rows: rows of a long table shown in report.md/html (the files have them all).
        progress: tqdm progress bar over dataset parts (``None``: only when stderr is a terminal).
    """

    plots: bool = True
    agent_csv: bool = True
    max_report_rows: int = 40
    progress: bool | None = None

    def __post_init__(self) -> None:
        if isinstance(self.max_report_rows, bool) or not isinstance(self.max_report_rows, int):
            raise RmpdataError(f"max_report_rows must be an integer, got {self.max_report_rows!r}")
        if self.max_report_rows < 1:
            raise RmpdataError(f"max_report_rows must be at least 1, got {self.max_report_rows}")


@dataclass(frozen=True)
class DatasetFigures:
    """Headline figures of one measured dataset."""

    label: str
    path: AnyPath
    source: str
    is_split: bool
    parent: str | None  # label of its parent among the inputs
    scenarios: int
    agents: int
    selected_agents: int
    selected_complete_share: float | None
    other_complete_share: float | None


@dataclass(frozen=True)
class ReportSummary:
    """Where a report was written and its headline figures."""

    out: Path
    report_md: Path
    report_html: Path
    tables: dict[str, Path]
    plots: dict[str, Path]
    datasets: tuple[DatasetFigures, ...]
    pairs: tuple[tuple[str, str], ...] = field(default_factory=tuple)  # (parent, split) labels
    notes: tuple[str, ...] = field(default_factory=tuple)

    def describe(self) -> str:
        """A few lines for a terminal: where the report is and selected vs other complete shares."""

        def pct(value: float | None) -> str:
            return "–" if value is None else f"{100 * value:.1f}%"

        lines = [f"report: {self.report_html}", f"        {self.report_md}"]
        for d in self.datasets:
            lines.append(
                f"  {d.label}: {d.scenarios:,} scenarios, {d.agents:,} agents; complete history: "
                f"selected {pct(d.selected_complete_share)}, others {pct(d.other_complete_share)}"
            )
        for parent, split in self.pairs:
            lines.append(f"  {split} is a split of {parent} (compared side by side)")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)
