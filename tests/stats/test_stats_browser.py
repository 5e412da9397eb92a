"""report.html as a person sees it: opened in real headless chromium, every image decoded, every table there."""

from __future__ import annotations

import re
from pathlib import Path

from browser_probe import chromium, probe_page, screenshot
from stats_scenes import HandScene, Track, random_patterns, write_hand_dataset

from rmpdata.stats import ReportConfig, make_report


def test_report_renders_in_chromium(tmp_path: Path) -> None:
    executable = chromium()
    rng = __import__("numpy").random.default_rng(11)
    scenes = [
        HandScene(
            f"b{i}",
            10,
            [Track("1" * 40, is_target=True, is_scored=True)]
            + [Track(p, is_sdc=j == 0) for j, p in enumerate(random_patterns(rng, 15, 40, 0.7))],
        )
        for i in range(4)
    ]
    data = write_hand_dataset(tmp_path / "browser_data", [scenes])
    summary = make_report([data], tmp_path / "report", config=ReportConfig(progress=False))
    page = summary.report_html.read_text()
    expected_tables = re.findall(r'<table class="stats" id="([^"]+)"', page)
    assert len(expected_tables) >= 8

    seen = probe_page(executable, page, tmp_path)

    assert len(seen["images"]) == len(summary.plots) == 3
    for image in seen["images"]:
        assert image["complete"] and image["width"] > 300 and image["height"] > 200, image
    assert [t["id"] for t in seen["tables"]] == expected_tables
    for table in seen["tables"]:
        assert table["columns"] > 0 and table["rows"] >= max(1, table["expected_rows"]), table

    pixels = screenshot(executable, summary.report_html, summary.out / "screenshot.png", tmp_path)
    assert pixels.shape[:2] == (2400, 1400)
    assert pixels.std() > 0.05  # text, tables and plots, not a blank page
