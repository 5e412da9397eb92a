"""Report layout fixes: the first-observed axis reaches the current step; wide tables wrap their headers."""

from __future__ import annotations

import polars as pl

from rmpdata.stats.plots import _first_step_keys
from rmpdata.stats.render import Section, TableBlock, render_html


def test_first_observed_axis_runs_to_the_current_step():
    # Agents first seen at steps 0..3 only, and some never: the axis still shows steps 0..10 of the history.
    table = pl.DataFrame({"first_observed_step": [0, 1, 3, None], "agents": [5, 2, 1, 4]})
    keys, labels = _first_step_keys(table, current_step=10)
    assert keys[:-1] == list(range(11)) and keys[-1] is None and labels[-1] == "never"
    assert _first_step_keys(table)[0][:-1] == [0, 1, 2, 3]  # without the current step: what was seen


def test_wide_table_headers_wrap(tmp_path):
    frame = pl.DataFrame({f"observed_fraction_quantile_{k}": [0.5] for k in range(14)})
    page = render_html(
        "t", [Section("s", blocks=(TableBlock(name="wide", caption="c", frame=frame),))], tmp_path
    )
    assert "observed_<wbr>fraction_<wbr>quantile_<wbr>0" in page and "overflow-wrap: anywhere" in page
