"""``pulsectl report``: one self-contained HTML file, every section and figure, rendered by a real browser.

The browser test opens the report in headless Chromium (Debian's ``chromium``) with a probe
appended to a copy of the page (the report itself has no script) that records, after the page
has loaded, each section's rendered height and each image's decoded width; it is skipped with
its reason only where no Chromium is installed (CI installs it).
"""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest

from pulsectl.cli import main
from pulsectl.commands.options import EXIT_ERROR
from pulsectl.report.engineer import SECTIONS

ROOT = Path(__file__).resolve().parents[2]
SHEAR = ROOT / "scenarios" / "rig_a_gap160_shear_test.toml"
CALIBRATED = ROOT / "docs" / "calibration" / "rig_a_paper.toml"


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.ids: list[str] = []
        self.images: list[str] = []
        self.links: list[str] = []
        self.scripts = 0
        self.cells: list[str] = []
        self._cell = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.append(a["id"])
        if tag == "img":
            self.images.append(a.get("src", ""))
        if tag in ("link", "script", "iframe") or "href" in a:
            self.links.append(a.get("href") or a.get("src") or tag)
        self.scripts += tag == "script"
        self._cell = tag == "td"

    def handle_data(self, data):
        if self._cell:
            self.cells.append(data)


def _report(tmp_path: Path, scenario: Path, *extra: str) -> Path:
    out = tmp_path / "report"
    assert main(["report", str(scenario), "--out", str(out), *extra]) == 0
    return out / "report.html"


@pytest.fixture(scope="module")
def shear_report(tmp_path_factory):
    return _report(tmp_path_factory.mktemp("r"), SHEAR)


def test_the_report_is_one_self_contained_file_with_every_section(shear_report):
    page = _Page()
    page.feed(shear_report.read_text(encoding="utf-8"))
    assert [s for s, _ in SECTIONS if s not in page.ids] == []
    # Nothing to fetch: no script, no stylesheet or frame, no link; every figure a PNG inside the file.
    assert page.links == [] and page.scripts == 0
    assert page.images, "the one-cycle plot"
    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert list(shear_report.parent.iterdir()) == [shear_report]


def test_the_inputs_name_their_sources(shear_report, tmp_path):
    text = shear_report.read_text(encoding="utf-8")
    # The three keys [powder.shear_test] fits are given with their standard errors, as the shear test's.
    for key in ("internal_friction_angle", "stationary_friction_angle", "tensile_strength"):
        row = re.search(rf"<td>powder\.{key}</td><td>[^<]+</td><td>([^<]+)</td>", text)
        assert row and row.group(1).startswith("shear test: ±"), key
    # A calibrated file's fitted keys are the calibration's, with the value ± SE its header gives.
    calibrated = _report(tmp_path, CALIBRATED).read_text(encoding="utf-8")
    lines = CALIBRATED.read_text(encoding="utf-8").splitlines()
    header = [line for line in lines if line.startswith("# ") and "±" in line]
    assert header
    for line in header:
        key = line[2:].split("=")[0].strip()
        row = re.search(rf"<td>{re.escape(key)}</td><td>[^<]+</td><td>([^<]+)</td>", calibrated)
        assert row and row.group(1).startswith("calibration:"), key
    assert "<td>silo.fill_volume</td><td>2.5 m^3</td><td>scenario file</td>" in calibrated


def test_tune_and_calibration_figures_are_embedded_where_asked(tmp_path):
    tune = tmp_path / "tune"
    assert main(["tune", str(ROOT / "scenarios" / "rig_a_gap160.toml"), "--out", str(tune)]) == 0
    page = _Page()
    page.feed(_report(tmp_path, ROOT / "scenarios" / "rig_a_gap160.toml", "--tune", str(tune)).read_text())
    assert "tune" in page.ids and len(page.images) == 2


def test_a_tune_directory_without_its_heatmap_is_one_line(tmp_path, capsys):
    argv = ["report", str(SHEAR), "--out", str(tmp_path / "r"), "--tune", str(tmp_path)]
    assert main(argv) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--tune" in err and "tune_heatmap.png" in err
    assert not (tmp_path / "r" / "report.html").exists()


_PROBE = """<script>
window.addEventListener("load", () => {
  const s = [...document.querySelectorAll("section")].map(e => e.id + ":" + e.offsetHeight);
  const i = [...document.images].map(e => (e.complete ? e.naturalWidth : -1));
  const p = document.createElement("pre"); p.id = "probe";
  p.textContent = "SECTIONS " + s.join(",") + " IMAGES " + i.join(",");
  document.body.appendChild(p);
});
</script>"""


def test_the_report_renders_in_a_real_browser(shear_report, tmp_path):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no Chromium installed here (apt-get install chromium); CI installs it")
    probed = tmp_path / "probed.html"
    probed.write_text(shear_report.read_text(encoding="utf-8").replace("</body>", _PROBE + "</body>"))
    run = subprocess.run(
        [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=20000",
         "--dump-dom", probed.as_uri()],
        capture_output=True, text=True, timeout=120,
    )
    found = re.search(r"SECTIONS ([\w:,-]*) IMAGES ([\d,-]*)", run.stdout)
    assert found, f"the page did not load in Chromium: {run.stderr[-2000:]}"
    heights = dict(item.split(":") for item in found.group(1).split(","))
    assert [s for s, _ in SECTIONS if int(heights.get(s, 0)) <= 0] == []
    widths = [int(w) for w in found.group(2).split(",")]
    assert widths and all(w > 0 for w in widths), widths
