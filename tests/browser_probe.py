"""A report page as a person sees it: headless chromium loads it and reports every image and table.

Import this (like ``sample_data``) from tests that check a self-contained HTML report.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

from sample_data import missing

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


def chromium() -> str:
    """The chromium executable, or skip/fail (``RMPDATA_REQUIRE_SAMPLES``) naming what to install."""
    path = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
    if path is None:
        missing(
            "chromium is not installed (apt-get install chromium); the report is not checked in a browser"
        )
    return path


def run_chromium(executable: str, profile: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [executable, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def probe_page(executable: str, page: str, work: Path) -> dict[str, Any]:
    """Load ``page`` (HTML text) in headless chromium; returns ``{"images": [...], "tables": [...]}``."""
    probe = work / "probe.html"
    probe.write_text(page.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    result = run_chromium(
        executable, work / "profile-dom", "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()
    )
    assert result.returncode == 0, result.stderr[-2000:]
    match = re.search(r'<pre id="rmpdata-probe">(.*?)</pre>', result.stdout, re.S)
    assert match, f"probe did not run; chromium said: {result.stderr[-2000:]}"
    return json.loads(match.group(1).replace("&quot;", '"').replace("&amp;", "&"))


def screenshot(
    executable: str, page: Path, out: Path, work: Path, *, width: int = 1400, height: int = 2400
) -> Any:
    """A screenshot of ``page`` (a file) as a pixel array ``(height, width, channels)``."""
    result = run_chromium(
        executable,
        work / "profile-shot",
        f"--window-size={width},{height}",
        f"--screenshot={out}",
        page.as_uri(),
    )
    assert result.returncode == 0 and out.is_file(), result.stderr[-2000:]
    from matplotlib.image import imread

    return imread(out)
