"""report.html as a person sees it: opened in real headless chromium, every image decoded, every table there."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

from sample_data import missing as _missing
from stats_scenes import HandScene, Track, random_patterns, write_hand_dataset

from rmpdata.stats import ReportConfig, make_report

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
)

# Appended to a copy of the page: after load, writes what the browser made of every image and table into
# the DOM, where --dump-dom shows it.
PROBE = """<script>
window.addEventListener('load', function () {
  var report = {
    images: Array.prototype.map.call(document.images, function (img) {
      return {id: img.id, complete: img.complete, width: img.naturalWidth, height: img.naturalHeight};
    }),
    tables: Array.prototype.map.call(document.querySelectorAll('table'), function (t) {
      return {id: t.id, rows: t.tBodies.length ? t.tBodies[0].rows.length : 0,
              columns: t.tHead ? t.tHead.rows[0].cells.length : 0,
              expected_rows: Number(t.getAttribute('data-rows'))};
    })
  };
  var out = document.createElement('pre');
  out.id = 'rmpdata-probe';
  out.textContent = JSON.stringify(report);
  document.body.appendChild(out);
});
</script>"""


def _chromium() -> str:
    path = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
    if path is None:
        _missing(
            "chromium is not installed (apt-get install chromium); the report is not checked in a browser"
        )
    return path


def _run(chromium: str, profile: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_report_renders_in_chromium(tmp_path: Path) -> None:
    chromium = _chromium()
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

    probe_page = tmp_path / "probe.html"
    probe_page.write_text(page.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    result = _run(
        chromium, tmp_path / "profile-dom", "--virtual-time-budget=10000", "--dump-dom", probe_page.as_uri()
    )
    assert result.returncode == 0, result.stderr[-2000:]
    match = re.search(r'<pre id="rmpdata-probe">(.*?)</pre>', result.stdout, re.S)
    assert match, f"probe did not run; chromium said: {result.stderr[-2000:]}"
    seen = json.loads(match.group(1).replace("&quot;", '"').replace("&amp;", "&"))

    assert len(seen["images"]) == len(summary.plots) == 3
    for image in seen["images"]:
        assert image["complete"] and image["width"] > 300 and image["height"] > 200, image
    assert [t["id"] for t in seen["tables"]] == expected_tables
    for table in seen["tables"]:
        assert table["columns"] > 0 and table["rows"] >= max(1, table["expected_rows"]), table

    screenshot = summary.out / "screenshot.png"
    result = _run(
        chromium,
        tmp_path / "profile-shot",
        "--window-size=1400,2400",
        f"--screenshot={screenshot}",
        summary.report_html.as_uri(),
    )
    assert result.returncode == 0 and screenshot.is_file(), result.stderr[-2000:]
    from matplotlib.image import imread

    pixels = imread(screenshot)
    assert pixels.shape[:2] == (2400, 1400)
    assert pixels.std() > 0.05  # text, tables and plots, not a blank page
