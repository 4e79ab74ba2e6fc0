"""`suspension-fmu report`: the page it writes, what is on it, and that a browser renders it.

The report is built once, by the console script in a child process (the command users type),
on a reduced set: the swing_arm FMU (built here from the source tree), five cases (a bump, the
5 mm step, the sine sweep, ISO 8608 class A and class E, which goes beyond the swing arm's
reach), convergence on swing_arm. The book's checks need the double wishbone, whose tables the
report then solves itself. The full report (`suspension-fmu report`, every case on every FMU of
dist/) takes a few minutes: README.
"""

import html.parser
import json
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import MODELS

CLI = str(Path(sys.executable).with_name("suspension-fmu"))
CASES = ["bump_50mm", "step_5mm", "sine_sweep_2mm", "iso8608_class_A", "iso8608_class_E"]
CHROMIUM = Path("/usr/bin/chromium")
# Every group of checks the report has, and the names of the book's three equations.
GROUPS = {"book", "gyroscopic", "statics", "energy", "convergence", "fmu = core", "runs", "wheel hop", "sweep"}
BOOK_EQUATIONS = ("eq 4.336", "eq 4.337", "eq 4.338")


class Page(html.parser.HTMLParser):
    """The rows of the table of checks (cells as text, the row's group) and every image's src."""

    def __init__(self):
        super().__init__()
        self.rows, self.images, self._row, self._cell, self._in_table = [], [], None, None, False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "table" and attrs.get("id") == "checks":
            self._in_table = True
        elif tag == "tr" and self._in_table:
            self._row = {"group": attrs.get("data-group"), "class": attrs.get("class"), "cells": []}
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []
        elif tag == "img":
            self.images.append(attrs.get("src"))

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row["cells"].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "tr" and self._row is not None:
            if self._row["group"] is not None:  # not the header
                self.rows.append(self._row)
            self._row = None
        elif tag == "table":
            self._in_table = False


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(the report folder, the command's process) of the reduced report."""
    from suspension_fmu.build import build_fmu

    tmp = tmp_path_factory.mktemp("report")
    fmu = build_fmu(MODELS / "swing_arm.toml", tmp / "dist", progress=lambda *_: None)
    out = tmp / "report"
    process = subprocess.run([CLI, "report", str(fmu), "--cases", *CASES, "--convergence", "swing_arm",
                              "--out", str(out)], capture_output=True, text=True, timeout=600)
    return out, process


@pytest.fixture(scope="module")
def page(built):
    out, _ = built
    parser = Page()
    parser.feed((out / "index.html").read_text(encoding="utf-8"))
    return parser


def test_the_command_writes_the_page(built):
    """Exit status 0 (the only failure is the one class E announces), a summary line, no
    traceback, and the page, its PNGs and checks.json in the folder."""
    out, process = built
    assert process.returncode == 0, process.stdout[-3000:] + process.stderr[-3000:]
    assert "Traceback" not in process.stderr
    assert "failed as their case announces (beyond reach), 0 failed" in process.stdout
    assert (out / "index.html").is_file() and (out / "checks.json").is_file()
    assert list(out.glob("*.png"))


def test_every_check_is_on_the_page_with_a_figure_and_a_status(built, page):
    """Every group of checks is there (the book's three equations, the gyroscopic moment, statics,
    energy, convergence, FMU = core for every run, the runs, wheel hop, the sweep), each row
    with a measured figure, a reference, a rule and pass/fail; the table is checks.json's."""
    out, _ = built
    assert {row["group"] for row in page.rows} == GROUPS
    for row in page.rows:
        name, subject, measured, reference, rule, status = row["cells"]
        assert any(ch.isdigit() for ch in measured), row
        assert reference and rule, row
        assert status in ("pass", "FAIL", "FAIL (expected)"), row
        assert "not computed" not in measured, row
    names = [row["cells"][0] for row in page.rows]
    for eq in BOOK_EQUATIONS:
        assert sum(n.startswith(eq) for n in names) == 1, eq
    for case in CASES:
        assert f"{case}: fmpy run" in names and f"{case}: FMU = core" in names, case
    table = json.loads((out / "checks.json").read_text(encoding="utf-8"))
    assert [c["name"] for c in table] == names
    assert [c["status"] for c in table] == [row["cells"][5] for row in page.rows]


def test_everything_passes_but_the_road_beyond_reach(page):
    """Class E rises above the swing arm's reach: its run is a reported failure (expected, the
    FMU's message naming the limit); its FMU = core row passes (both refuse at the same time);
    every other row passes."""
    for row in page.rows:
        name, subject, measured, _, _, status = row["cells"]
        if name == "iso8608_class_E: fmpy run":
            assert status == "FAIL (expected)" and row["class"] == "expected", row
            assert "refused after t = " in measured and "beyond the reach of the mechanism" in measured, row
        else:
            assert status == "pass", row


def test_the_measured_figures_are_the_physics(page):
    """A few figures read back from the page: the book's 0.404396 N m, the gyroscopic moment
    I_spin w_spin W = 400 N m at 50 rad/s and 10 rad/s, FMU = core bit-identical."""
    rows = {row["cells"][0]: row["cells"] for row in page.rows}
    assert "0.404396" in rows["eq 4.338: moment balance of the lower wishbone about G2"][2]
    assert "400.000000 N·m" in rows["gyroscopic moment, spin 50 rad/s, arm 10 rad/s"][2]
    assert rows["bump_50mm: FMU = core"][2] == "largest difference 0 of peak (bit-identical)"


def test_every_image_exists_and_decodes(built, page):
    """Every <img> is a PNG in the report folder (no network, no absolute path) that decodes to a
    non-empty picture; one figure per run that ran, one kinematics figure, the transmissibility."""
    import matplotlib.image

    out, _ = built
    assert len(page.images) == len(set(page.images)) >= len(CASES) - 1 + 2
    for src in page.images:
        assert "/" not in src and src.endswith(".png"), src
        data = (out / src).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", src
        picture = matplotlib.image.imread(out / src)
        assert picture.shape[0] > 100 and picture.shape[1] > 100 and np.ptp(picture) > 0, src
    assert "kinematics_swing_arm.png" in page.images and "transmissibility_swing_arm.png" in page.images


def test_a_users_mistake_is_one_line(built, tmp_path):
    """No FMU file, a case that is not there, a convergence FMU not in the report: "error: ..."
    naming it and the fix, exit 1, no traceback, no page."""
    out, _ = built
    fmu = str(out.parent / "dist" / "swing_arm.fmu")
    for args, message in ((["no_such.fmu"], "error: no_such.fmu: FMU does not exist"),
                          ([fmu, "--cases", "bumpp"], "error: --cases bumpp: no cases/bumpp.json"),
                          ([fmu, "--convergence", "hmmwv_front"], "error: --convergence hmmwv_front: not one of")):
        process = subprocess.run([CLI, "report", *args, "--out", str(tmp_path)], capture_output=True,
                                 text=True, timeout=120)
        assert process.returncode == 1 and "Traceback" not in process.stderr, process.stderr
        assert process.stderr.startswith(message) and process.stderr.count("\n") == 1, process.stderr
        assert not (tmp_path / "index.html").exists()


def test_a_refusal_the_case_does_not_announce_is_a_failure():
    """A run refused although the sidecar does not list the model as beyond reach: a plain FAIL
    (the command's exit status 1), not an expected one."""
    from suspension_fmu.report import Run
    from suspension_fmu.report_checks import run_check

    refused = Run("swing_arm", "bump_50mm", None, 1.0, 1e-3, beyond_reach=False, reached=0.5, message="x")
    check = run_check(refused)
    assert not check.passed and not check.expected and check.status == "FAIL"
    announced = Run("swing_arm", "iso8608_class_E", None, 5.0, 1e-3, beyond_reach=True, reached=3.2, message="x")
    assert run_check(announced).status == "FAIL (expected)"


# -- the browser ------------------------------------------------------------------------------

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--remote-debugging-pipe"]
IMAGES = """JSON.stringify(Array.prototype.map.call(document.images, function (img) {
  return {src: img.getAttribute("src"), complete: img.complete, width: img.naturalWidth}; }))"""


def chromium_or_skip():
    if CHROMIUM.is_file():
        return str(CHROMIUM)
    if os.environ.get("REQUIRE_CHROMIUM") == "1":
        pytest.fail(f"REQUIRE_CHROMIUM=1 but {CHROMIUM} is missing (apt-get install chromium)")
    pytest.skip(f"{CHROMIUM} is not installed (REQUIRE_CHROMIUM=1 makes this a failure)")


class DevTools:
    """Chromium driven over the DevTools protocol on --remote-debugging-pipe: it reads commands
    on its fd 3 and writes answers and events on its fd 4, each a JSON text ended by a NUL."""

    def __init__(self, chromium, profile):
        commands_r, self.commands = os.pipe()
        self.answers, answers_w = os.pipe()

        def wire():  # in the child, before exec: the pipes become its fds 3 and 4
            os.dup2(commands_r, 3)
            os.dup2(answers_w, 4)

        self.log = tempfile.TemporaryFile()  # Chromium's stderr (a pipe could fill up and stall it)
        self.process = subprocess.Popen([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
                                        stdout=subprocess.DEVNULL, stderr=self.log,
                                        preexec_fn=wire, close_fds=False)
        os.close(commands_r)
        os.close(answers_w)
        self.buffer, self.events, self.next_id = b"", [], 0

    def send(self, method, session=None, **params):
        """Send a command and wait for its answer (events on the way are kept in self.events)."""
        self.next_id += 1
        message = {"id": self.next_id, "method": method, "params": params}
        if session:
            message["sessionId"] = session
        os.write(self.commands, json.dumps(message).encode() + b"\0")
        answer = self.wait(lambda m: m.get("id") == self.next_id)
        assert "error" not in answer, (method, answer)
        return answer.get("result", {})

    def wait(self, wanted, timeout=60.0):
        """The first message for which wanted(message) is true."""
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self.buffer:
                text, self.buffer = self.buffer.split(b"\0", 1)
                message = json.loads(text)
                if "method" in message:
                    self.events.append(message)
                if wanted(message):
                    return message
            left = deadline - time.monotonic()
            assert left > 0, "Chromium did not answer in time"
            ready, _, _ = select.select([self.answers], [], [], left)
            if ready:
                chunk = os.read(self.answers, 1 << 20)
                assert chunk, "Chromium closed the pipe: " + self.stderr()[-2000:]
                self.buffer += chunk

    def stderr(self):
        self.log.seek(0)
        return self.log.read().decode(errors="replace")

    def close(self):
        """Browser.close, and the process gone (killed if it does not end within 30 s)."""
        try:
            os.write(self.commands, json.dumps({"id": 0, "method": "Browser.close"}).encode() + b"\0")
            self.process.wait(timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            self.process.kill()
            self.process.wait()
        finally:
            os.close(self.commands)
            os.close(self.answers)
            self.log.close()


def render(chromium, page_file):
    """(every image's state after the load event, every console message, JS exception and
    browser log entry of level warning or error) of `page_file` in a fresh headless Chromium."""
    with tempfile.TemporaryDirectory(prefix="report_chromium_") as profile:
        browser = DevTools(chromium, profile)
        try:
            target = browser.send("Target.createTarget", url="about:blank")["targetId"]
            session = browser.send("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
            for domain in ("Page", "Runtime", "Log"):
                browser.send(f"{domain}.enable", session)
            browser.events.clear()  # what about:blank did
            browser.send("Page.navigate", session, url=page_file.as_uri())
            browser.wait(lambda m: m.get("method") == "Page.loadEventFired" and m.get("sessionId") == session)
            images = json.loads(browser.send("Runtime.evaluate", session, expression=IMAGES,
                                             returnByValue=True)["result"]["value"])
        finally:
            browser.close()
    problems = []
    for event in browser.events:
        method, params = event["method"], event.get("params", {})
        if method == "Runtime.consoleAPICalled":
            problems.append(f"console.{params['type']}: {params['args']}")
        elif method == "Runtime.exceptionThrown":
            problems.append(f"exception: {params['exceptionDetails']}")
        elif method == "Log.entryAdded" and params["entry"]["level"] in ("warning", "error"):
            problems.append(f"log {params['entry']['level']}: {params['entry']['text']} {params['entry'].get('url', '')}")
    return images, problems


def test_the_page_renders_in_chromium(built):
    """Headless Chromium opens index.html from disk (no network), driven over the DevTools
    protocol: after the load event every image has loaded (naturalWidth > 0), and there was no
    console message, no script exception and no browser log warning or error. The same check on
    a copy of the page with a missing image and a console.error is seen to fail both ways."""
    chromium = chromium_or_skip()
    out, _ = built
    text = (out / "index.html").read_text(encoding="utf-8")
    images, problems = render(chromium, out / "index.html")
    assert len(images) == text.count("<img ") > 0, images
    for image in images:
        assert image["complete"] and image["width"] > 0, image
    assert problems == [], problems
    broken = out / "broken.html"
    broken.write_text(text.replace("</body>", "<img src='missing.png'><script>console.error('x')</script></body>"),
                      encoding="utf-8")
    try:
        images, problems = render(chromium, broken)
    finally:
        broken.unlink()
    assert [i["width"] for i in images if i["src"] == "missing.png"] == [0]
    assert any("missing.png" in p for p in problems) and any(p.startswith("console.error") for p in problems), problems
