"""rolldesign report: the HTML page in a real headless browser (Debian's chromium): it loads, no
image is broken, the verdict comes first, values over a limit are marked, its tables hold the
JSON artifact's numbers and, for the bundled paper specs only, the papers' tables; a verify.json of
the same spec is read back instead of running verify again."""

from __future__ import annotations

import dataclasses
import html
import json
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rolldesign.cli import app
from rolldesign.emit.jsonout import emit_json
from rolldesign.analysis.plots import PANELS
from rolldesign.analysis.report import PAPER_TABLE14, _fmt, _get

from .helpers import ROOT, design_for

SPECS = ("mmst_table2", "lmi_bus")

# Every test here builds report pages (a design, the simulations, verify, a browser): 10 .. 35 s each.
pytestmark = pytest.mark.slow

# Appended to a copy of the page (the report itself has no script): after the load event it
# records every image's decoded size and every JSON-backed cell as the browser rendered it.
PROBE = """<script>
window.addEventListener("load", function () {
  var imgs = Array.from(document.images).map(function (i) {
    return {alt: i.alt, w: i.naturalWidth, h: i.naturalHeight, ok: i.complete && i.naturalWidth > 0}; });
  var cells = Array.from(document.querySelectorAll("td[data-json]")).map(function (td) {
    return [td.dataset.json, td.dataset.value, td.textContent]; });
  var over = Array.from(document.querySelectorAll("td.over")).map(function (td) {
    return [td.textContent, getComputedStyle(td).color]; });
  var first = document.querySelector("section").id;
  var pre = document.createElement("pre"); pre.id = "probe";
  pre.textContent = JSON.stringify({images: imgs, cells: cells, over: over, first: first, title: document.title});
  document.body.appendChild(pre);
});
</script>
"""


def _chromium() -> str:
    path = "/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else shutil.which("chromium")
    if path is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (apt-get install chromium); required in CI")
        pytest.skip("chromium not installed (apt-get install chromium)")
    return path


def _browser(page: Path, tmp: Path, *extra: str) -> str:
    cmd = [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp / 'chromium-profile'}", *extra, page.as_uri()]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    """Both bundled specs through the command (short runs, a small Monte Carlo)."""
    out = tmp_path_factory.mktemp("report")
    r = CliRunner().invoke(app, ["report", *(str(ROOT / "specs" / f"{s}.yaml") for s in SPECS), "--out", str(out),
                                 "--monte-carlo", "2", "--duration", "4", "--no-verify"])
    assert r.exit_code == 0, r.output
    return {s: out / s / "report.html" for s in SPECS}


@pytest.fixture(scope="module")
def rendered(pages, tmp_path_factory):
    """Per spec: the DOM after load (with the probe's record) and a screenshot."""
    tmp = tmp_path_factory.mktemp("browser")
    out = {}
    for name, page in pages.items():
        probed = tmp / f"{name}_probed.html"
        text = page.read_text()
        probed.write_text(text.replace("</body>", PROBE + "</body>"))
        dom = _browser(probed, tmp, "--dump-dom")
        m = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
        assert m, "the page did not finish loading (no probe record)"
        shot = tmp / f"{name}.png"
        _browser(page, tmp, "--window-size=1280,2400", "--hide-scrollbars", f"--screenshot={shot}")
        out[name] = {"dom": dom, "probe": json.loads(html.unescape(m.group(1))), "shot": shot, "html": text}
    return out


class _Tables(HTMLParser):
    """caption -> rows of cell texts, from HTML."""

    def __init__(self):
        super().__init__()
        self.tables, self._cap, self._rows, self._cell, self._in = {}, None, None, None, None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self._cap, self._rows = "", []
        elif tag == "caption":
            self._in = "caption"
        elif tag == "tr" and self._rows is not None:
            self._rows.append([])
        elif tag in ("td", "th") and self._rows is not None:
            self._cell, self._in = "", "cell"

    def handle_endtag(self, tag):
        if tag == "caption":
            self._in = None
        elif tag in ("td", "th") and self._cell is not None:
            self._rows[-1].append(self._cell.strip())
            self._cell, self._in = None, None
        elif tag == "table" and self._rows is not None:
            self.tables[self._cap.strip()] = self._rows
            self._rows = None

    def handle_data(self, data):
        if self._in == "caption":
            self._cap += data
        elif self._in == "cell":
            self._cell += data


def _tables(dom: str) -> dict[str, list[list[str]]]:
    p = _Tables()
    p.feed(dom)
    return p.tables


@pytest.mark.parametrize("name", SPECS)
def test_page_loads_with_no_broken_image(rendered, name):
    probe = rendered[name]["probe"]
    assert probe["title"] == f"rolldesign report: {name}"
    n_maneuvers = len(design_for(name).spec.maneuvers)
    # the panels of every maneuver, the verdict's two charts, the braking-cost chart, and on the
    # MMST page four panels of the paper's elk test on its car
    assert len(probe["images"]) == len(PANELS) * n_maneuvers + 3 + (4 if name == "mmst_table2" else 0)
    broken = [i["alt"] for i in probe["images"] if not i["ok"]]
    assert not broken, broken
    assert all(i["w"] == 700 and i["h"] > 0 for i in probe["images"])  # 7 in wide at 100 dpi
    assert rendered[name]["shot"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("name", SPECS)
def test_the_verdict_comes_first_and_values_over_the_limit_are_red(rendered, name):
    """The first section is the verdict: the design set's margins, the closed loop at the worst
    case, a row per grid point, the gain schedule and peak |LTR_d| charts. Every number above the
    LTR limit in a table is marked (rendered red): here the uncontrolled peaks, in the verdict's
    table and the gain table alike."""
    probe, dom = rendered[name]["probe"], rendered[name]["dom"]
    assert probe["first"] == "verdict"
    d = design_for(name)
    limit = d.spec.limits.ltr_limit
    tables = _tables(dom)
    cap = next(c for c in tables if c.startswith("Per grid point: the design set at the shipped gains"))
    rows = tables[cap]
    assert len(rows) == 1 + len(d.gains.entries)
    head = rows[0]
    for row, e in zip(rows[1:], d.gains.entries):
        assert float(row[head.index("design set peak |LTR|")]) == pytest.approx(e.peak_ltr, rel=5e-6)
        assert float(row[head.index("margin")]) == pytest.approx(limit - e.peak_ltr, rel=1e-5, abs=1e-12)
    assert "Design set holds at" in dom and "Closed loop at the worst case" in dom
    assert "verify: not run for this page" in dom  # --no-verify
    over = [text for text, _ in probe["over"]]
    uncontrolled = [_fmt(e.peak_ltr_uncontrolled) for e in d.gains.entries if e.peak_ltr_uncontrolled > limit]
    for text in uncontrolled:
        assert over.count(text) >= 2, text  # the verdict's table and the gain table
    assert all(colour == "rgb(164, 14, 38)" for _, colour in probe["over"])  # td.over's colour
    alts = [i["alt"] for i in probe["images"]]
    assert alts[0].startswith("Gain schedule against CG height") and alts[1].startswith("Peak |LTR_d| against CG")


@pytest.mark.parametrize("name", SPECS)
def test_page_is_self_contained(rendered, name):
    text = rendered[name]["html"]
    assert not re.findall(r'(?:src|href)="(?!data:image/png;base64,|#)', text)
    assert "<script" not in text and "<link" not in text and "url(" not in text


@pytest.mark.parametrize("name", SPECS)
def test_tables_hold_the_json_numbers(rendered, name):
    artifact = json.loads(emit_json(design_for(name)))
    cells = rendered[name]["probe"]["cells"]
    seen = set()
    for path, value, text in cells:
        want = _get(artifact, path)
        if want is None:
            assert value == "null"
        elif isinstance(want, bool):
            assert value == ("true" if want else "false") and text == ("yes" if want else "no")
        elif isinstance(want, (int, float)):
            assert value == repr(want), path  # the exact JSON number
            assert text == _fmt(want), path  # shown to 6 significant digits
            assert float(text) == pytest.approx(want, rel=5e-6, abs=1e-300), path
        else:
            assert value == text == str(want), path
        seen.add(path)
    n = artifact["grid"]["n_models"]
    for i in range(n):  # every gain, every bank model
        assert f"gains.entries.{i}.gain" in seen and f"gains.entries.{i}.peak_ltr_simulation" in seen
        assert f"estimator.models.{i}.ad.1.0" in seen and f"estimator.models.{i}.bd.1" in seen
    if "sliding_mode" in artifact:  # every LMI margin of both tables
        for kind in ("scheduled", "robust"):
            for i in range(len(artifact["sliding_mode"][kind]["points"])):
                assert f"sliding_mode.{kind}.points.{i}.verified_max_eig_lyapunov" in seen
                assert f"sliding_mode.{kind}.points.{i}.certificate_balanced.min_eig_p" in seen
        assert "sliding_mode.robust.certificate_common_p.max_eig_lyapunov" in seen


def test_mmst_page_shows_table_14_beside_the_gains_and_the_elk_comparison(rendered):
    tables = _tables(rendered["mmst_table2"]["dom"])
    rows = tables["Table (14) and rolldesign"]
    assert rows[0] == ["h [m]", "table (14) |K|", "rolldesign K", "difference", "peak |LTR| at K"]
    gains = json.loads(emit_json(design_for("mmst_table2")))["gains"]["entries"]
    assert len(rows) == 1 + len(gains)
    for row, e in zip(rows[1:], gains):
        assert float(row[1]) == PAPER_TABLE14[e["cg_height_m"]]
        assert row[2] == _fmt(e["gain_physical"])
        assert abs(float(row[3].rstrip(" %"))) < 2.0  # within 2 % (docs/reproduction.md)
    # The spec's maneuvers at the worst case (h = 0.85 m), where the adaptive controller (on the
    # right model from the start: the initial model is the worst case) brakes as the robust one.
    assert sum(cap.startswith("Summary of") for cap in tables) == 2  # step and elk
    dom = rendered["mmst_table2"]["dom"]
    assert "true vehicle h=0.85 m k=36000 c=5000" in dom and "true vehicle at the grid's worst case" in dom
    summary = next(rows for cap, rows in tables.items() if cap.startswith("Summary of 'elk'"))
    col = {h: i for i, h in enumerate(summary[0])}
    elk = {r[0]: r for r in summary[1:]}
    assert float(elk["none"][col["peak |LTR|"]]) > 1.0
    assert elk["adaptive"][col["model at end (h [m])"]] == elk["robust"][col["model at end (h [m])"]] == "7 (0.85)"
    # The paper's own elk test on its car (h = 0.5 m, Fig. 4-7), in the reproduction section.
    summary = tables["The paper's elk test on its car, h = 0.5 m"]
    elk = {r[0]: r for r in summary[1:]}
    assert float(elk["none"][col["peak |LTR|"]]) > 1.0
    assert float(elk["adaptive"][col["peak |LTR|"]]) <= 1.0 and float(elk["robust"][col["peak |LTR|"]]) <= 1.0
    assert float(elk["adaptive"][col["peak brake [N]"]]) < float(elk["robust"][col["peak brake [N]"]])
    assert float(elk["adaptive"][col["speed lost [m/s]"]]) < float(elk["robust"][col["speed lost [m/s]"]])
    study = tables["Right model per true CG height (adaptive, ideal sensors)"]
    assert [r[3] for r in study[1:]] == ["yes"] * 8
    assert "Adaptive against robust" in dom and "selected at the end in 2 of 2 runs" in dom


@pytest.mark.parametrize("name", SPECS)
def test_page_shows_the_braking_cost_on_the_standard_maneuvers(rendered, name):
    """The section of analysis/compare.py: every standard maneuver at the grid's lowest and highest
    CG height, and the ordinary drive, which under the |a_y| threshold law of both specs never
    brakes; its peak |a_y| stays under 3 m/s^2 on the Table 2 car, and the page says that it does
    not on the bus at 40 m/s."""
    from rolldesign.analysis.compare import DRIVE_COLUMNS, MANEUVER_COLUMNS, STANDARD_MANEUVERS

    dom = rendered[name]["dom"]
    assert '<section id="braking-cost">' in dom and "Braking cost on standard maneuvers</a>" in dom
    hs = sorted({p.params.h for p in design_for(name).points})
    heights = [f"{h:.2f}" for h in dict.fromkeys((hs[0], hs[-1]))]
    tables = _tables(dom)
    rows = tables["Braking cost per true CG height and maneuver"]
    assert rows[0] == list(MANEUVER_COLUMNS)
    assert [r[:2] for r in rows[1:]] == [[h, n] for h in heights for n, _ in STANDARD_MANEUVERS]
    col = {c: i for i, c in enumerate(MANEUVER_COLUMNS)}
    for r in rows[1:]:
        for who in ("adaptive", "robust"):
            assert float(r[col[f"peak |LTR| {who}"]]) <= float(r[col["peak |LTR| none"]])
            assert float(r[col[f"impulse {who} [N s]"]]) >= 0
    drive = tables["Time spent braking in the ordinary drive"]
    assert drive[0] == list(DRIVE_COLUMNS) and [r[0] for r in drive[1:]] == heights
    assert all(r[3] == r[4] == "0.000" for r in drive[1:])
    ordinary = all(float(r[1]) < 3.0 for r in drive[1:])
    assert ordinary == (name == "mmst_table2")
    assert ("it stays below 3 m/s^2" in dom) == ordinary and ("above the 3 m/s^2 of an ordinary drive" in dom) != ordinary


def test_lmi_page_shows_table_1_beside_the_step_test(rendered):
    from rolldesign.design.slidingmode import TABLE1_NO_CONTROL, TABLE1_ROWS, TABLE1_SLIDING, paper_step_test

    d = design_for("lmi_bus")
    ref = paper_step_test(d.spec, sliding=d.sliding)
    rows = _tables(rendered["lmi_bus"]["dom"])["Table 1 and rolldesign"]
    assert [r[0] for r in rows[1:]] == list(TABLE1_ROWS)
    for i, row in enumerate(rows[1:]):
        assert float(row[1]) == TABLE1_NO_CONTROL[i] and float(row[3]) == TABLE1_SLIDING[i]
        assert row[2] == _fmt(float(ref.uncontrolled.rms[i]))
        assert row[4] == _fmt(float(ref.scheduled.rms[i])) and row[5] == _fmt(float(ref.robust.rms[i]))


def test_report_without_gains_or_sliding_mode_says_so():
    """A spec without a design section: only the uncontrolled car, the sections say why."""
    from rolldesign.analysis.report import render_html, report_content

    d = design_for("mmst_table2", no_design=True)
    content = report_content(d, duration_s=0.5, monte_carlo_runs=0)
    page = render_html(content)
    assert "no proportional gains" in page and "no LMI design" in page and "no gains to judge" in page
    assert [s.id for s in content.sections] == ["verdict", "spec", "estimator", "gains", "lmi", "simulations"]
    assert page == render_html(content)


def test_report_shows_the_verify_result():
    """The verify section (a reduced case: one grid point, a coarse OCP grid): the table of worst
    inputs with the exact peaks of the VerifyResult, marked over the limit, the verdict (first
    section: verify breaks 1 of 1 points), the worst-input plots, verify's peaks on the chart; and
    the same summary read back from the verify.json text gives the same section, but for the
    sentence that says it was reused."""
    import base64

    from rolldesign.analysis.report import _verify_section, render_html, report_content
    from rolldesign.analysis.verify import run_verify, verify_json
    from rolldesign.analysis.verify_summary import load_verify_json, verify_summary

    d = design_for("mmst_table2", overrides={"uncertainty": {"cg_height_m": [0.85]},
                                             "verify": {"intervals": 75, "smoothing_mps2": [1.0, 0.3]}})
    res = run_verify(d)
    vs = verify_summary(res)
    content = report_content(d, duration_s=0.5, monte_carlo_runs=0, verify=vs)
    sec = [s for s in content.sections if s.id == "verify"][0]
    table = [b.table for b in sec.blocks if b.kind == "table"][0]
    assert len(table.rows) == len(res.cases)
    for row, case in zip(table.rows, res.cases):
        assert row[2].text == case.controller and float(row[6].text) == pytest.approx(case.peak_ltr, rel=1e-5)
        assert row[6].over == (case.peak_ltr > d.spec.limits.ltr_limit)
    assert any("NOT a worst case" in b.text for b in sec.blocks)  # the step steer is beaten (docs/verify.md)
    images = [im for b in sec.blocks if b.kind == "figures" for im in b.images]
    assert images and all(im.png.startswith(b"\x89PNG") for im in images)
    verdict = content.sections[0]
    assert verdict.id == "verdict"
    fails = [b.text for b in verdict.blocks if b.kind == "status" and b.status == "fail"]
    assert any(t.startswith("verify breaks the limit at 1 of 1 grid points") for t in fails), fails
    head = [b.table for b in verdict.blocks if b.kind == "table"][0]
    col = head.columns.index("verify proportional")
    assert float(head.rows[0][col].text) == pytest.approx(res.cases[0].peak_ltr, rel=1e-5) and head.rows[0][col].over
    page = render_html(content)
    assert "Adversarial verification" in page and "Read back from the verify.json" not in page
    assert base64.b64encode(images[0].png).decode("ascii")[:200] in page
    # The path of a reused file: the same text, parsed the same way.
    plots = dict(vs.plots)
    again = load_verify_json(verify_json(res), spec_sha256=d.spec_sha256, plots=plots)
    assert again == vs
    reused = _verify_section(d, dataclasses.replace(again, reused=True))
    assert reused.blocks[1:] == sec.blocks[1:]
    assert reused.blocks[0].text.startswith("Read back from the verify.json of an earlier `rolldesign verify` run")


def test_report_without_verify_says_how_to_run_it():
    from rolldesign.analysis.report import render_html, report_content

    d = design_for("mmst_table2", overrides={"uncertainty": {"cg_height_m": [0.85]}})
    page = render_html(report_content(d, duration_s=0.5, monte_carlo_runs=0))
    assert "rolldesign verify specs/mmst_table2.yaml" in page


def test_a_users_page_says_nothing_of_the_papers(tmp_path):
    """A spec made by `rolldesign init` is the MMST paper's Table 2 car under the user's name: its
    page has no reproduction section, no paper table, test or figure; only the method's equations
    are cited ("MMST eq. (11), (13)"), and the user's own description (the subtitle) is theirs."""
    from rolldesign.analysis.report import render_html, report_content
    from rolldesign.design.compose import design
    from rolldesign.spec.loader import load_spec

    from .helpers import cli

    path = tmp_path / "my_car.yaml"
    assert cli("init", path).exit_code == 0
    text = path.read_text()
    assert "\nname: my_car\n" in text
    path.write_text(text.replace("cg_height_m: {from: 0.50, to: 0.85, step: 0.05}", "cg_height_m: [0.5, 0.85]", 1))
    ls = load_spec(path)
    content = report_content(design(ls.spec, source_name=ls.source_name), duration_s=0.5, monte_carlo_runs=0)
    assert "reproduction" not in [s.id for s in content.sections]
    page = render_html(content)
    body = re.sub(r'<p class="subtitle">.*?</p>', "", re.sub(r"<img [^>]*>", "", page), flags=re.S)
    body = html.unescape(body).replace("MMST eq.", "")
    for word in ("paper", "MMST", "Table 1", "Table 2", "table (14)", "Fig.", "mmst_table2", "lmi_bus",
                 "Reproduction", "section 4"):
        assert word not in body, word
    assert "true vehicle at the grid's worst case, h=0.85 m" in body
