"""The run report as a browser lays it out: headless Chromium at 1280 and 800 px.

A script added to a copy of the page measures, once it has loaded, every element's box against
the page's width (an element inside a scrolling or closed container is that container's
business: the container itself must fit), and the page's own scrollWidth against its
clientWidth; Chromium prints the DOM with the result (``--dump-dom``).
"""

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from dacdr.cli import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [pytest.mark.skipif(CHROMIUM is None, reason="no headless Chromium on this machine (Debian's chromium "
                                "package, which .ci/run installs): the report's layout in a browser is not checked"),
              pytest.mark.xdist_group("report_browser")]   # its module fixture made once (on one pytest-xdist worker)

MEASURE = """<script>
window.addEventListener('load', function () {
  var W = document.documentElement.clientWidth, wide = [];
  function contained(el) {
    for (var p = el.parentElement; p; p = p.parentElement) {
      var o = getComputedStyle(p).overflowX;
      if (o === 'auto' || o === 'scroll') return true;
      if (p.tagName === 'DETAILS' && !p.open) return true;
    }
    return false;
  }
  document.querySelectorAll('body *').forEach(function (el) {
    var r = el.getBoundingClientRect();
    if (r.width === 0 && r.height === 0) return;
    if ((r.right > W + 0.5 || r.left < -0.5) && !contained(el))
      wide.push(el.tagName + (el.id ? '#' + el.id : '') + ' ' + Math.round(r.left) + '..' + Math.round(r.right));
  });
  var out = {clientWidth: W, scrollWidth: document.documentElement.scrollWidth, wide: wide,
             images: Array.from(document.images).map(function (i) {
               return {alt: i.alt, cls: i.className, natural: i.naturalWidth,
                       shown: i.getBoundingClientRect().width}; }),
             differ: Array.from(document.querySelectorAll('#differ tr.diff td:first-child'))
                       .map(function (td) { return td.textContent; })};
  var pre = document.createElement('pre');
  pre.id = 'dacdr-measured';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""


def measure(page, width, tmp_path):
    """Load ``page`` (HTML text) in headless Chromium ``width`` px wide; what MEASURE found."""
    copy = tmp_path / f"measured-{width}.html"
    copy.write_text(page.replace("</body>", MEASURE + "</body>"))
    proc = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                           f"--window-size={width},900", "--virtual-time-budget=10000", "--dump-dom", copy.as_uri()],
                          capture_output=True, text=True, timeout=180)
    m = re.search(r'<pre id="dacdr-measured">(.*?)</pre>', proc.stdout, re.S)
    assert m, proc.stderr[-2000:]
    return json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&").replace("&lt;", "<")
                      .replace("&gt;", ">"))


@pytest.fixture(scope="module")
def three_runs(tmp_path_factory, mujoco_run, paper_dir):
    """Case 2 on mujoco (2 s); case 2 without its filter with another sigma; case 2 with a lossy
    delayed link (its conditions' tables); all 2 s."""
    root = tmp_path_factory.mktemp("report")
    nof, lossy = root / "nofilter", root / "lossy"
    assert main(["run", str(paper_dir / "case2_nofilter.toml"), "--out", str(nof), "--duration", "2",
                 "--set", "experiment.plant=\"linear-sampled\""]) == 0
    assert main(["run", str(paper_dir / "case2.toml"), "--out", str(lossy), "--duration", "2",
                 "--set", "experiment.plant=\"linear-sampled\"", "--set", "network.delay=0.01",
                 "--set", "network.loss=0.2"]) == 0
    return [mujoco_run, nof, lossy]


@pytest.mark.parametrize("width", [1280, 800])
def test_the_report_fits_the_page_and_compares(tmp_path, three_runs, width):
    import dacdr
    out = tmp_path / "report.html"
    assert main(["report", *map(str, three_runs), "--out", str(out)]) == 0
    page = out.read_text()
    package = str(Path(dacdr.__file__).resolve().parent.parent)          # the installed copy's folder
    assert package not in page and "site-packages" not in page
    got = measure(page, width, tmp_path)
    assert got["scrollWidth"] <= got["clientWidth"], got
    assert got["wide"] == [], got["wide"][:20]
    # the keys in which the runs differ, highlighted: the plant, the filter, the network
    assert {"experiment.plant", "experiment.name", "network.delay"} <= set(got["differ"]), got["differ"]
    # the compare figures (run 1's errors and alpha_i against each other's) and every image drawn, within the page
    compare = [im for im in got["images"] if "compare" in im["cls"]]
    assert len(compare) == 4 and all(im["natural"] > 0 for im in compare), got["images"]
    assert all(0 < im["shown"] <= got["clientWidth"] for im in got["images"]), got["images"]
