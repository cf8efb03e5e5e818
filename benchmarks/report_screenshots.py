"""Screenshots of a run's report in headless Chromium: desktop (1366 CSS px), phone (390
CSS px) and the first printed pages, into docs/.

    python benchmarks/report_screenshots.py RUN_DIR [--out docs] [--name deployed] [--no-print]

``--name held`` writes ``report_held_1366.png`` and ``report_held_390.png``; the
README shows ``report_deployed_1366.png`` (a deployed night of the demo).

The phone view is the report in a 390-px frame (a headless window is at least 500 px
wide); the printed page is ``--print-to-pdf`` turned into PNG by poppler's pdftoppm.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import tempfile
from pathlib import Path


def chrome(*args: str, tmp: Path) -> None:
    exe = shutil.which("chromium") or "chromium"
    subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                    f"--user-data-dir={tmp / 'chrome'}", "--virtual-time-budget=10000", *args],
                   check=True, capture_output=True, timeout=180)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs")
    ap.add_argument("--name", default="deployed")
    ap.add_argument("--no-print", action="store_true", help="no printed pages")
    a = ap.parse_args()
    wide, narrow = a.out / f"report_{a.name}_1366.png", a.out / f"report_{a.name}_390.png"
    report = (a.run / "report.html").resolve()
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        chrome("--window-size=1366,2600", f"--screenshot={wide}", report.as_uri(), tmp=tmp)
        frame = tmp / "frame.html"
        frame.write_text(f"<!DOCTYPE html><html><body style='margin:0'><iframe src='{report.as_uri()}' "
                         "style='border:0;width:390px;height:2400px;display:block'></iframe></body></html>")
        chrome("--window-size=390,2400", f"--screenshot={narrow}", frame.as_uri(), tmp=tmp)
        if a.no_print:
            return
        pdf = tmp / "report.pdf"
        chrome("--no-pdf-header-footer", f"--print-to-pdf={pdf}", report.as_uri(), tmp=tmp)
        subprocess.run(["pdftoppm", "-r", "70", "-png", "-f", "1", "-l", "4", str(pdf), str(tmp / "page")],
                       check=True)
        for i, p in enumerate(sorted(tmp.glob("page-*.png")), 1):
            shutil.copy(p, a.out / f"report_print_{i}.png")


if __name__ == "__main__":
    main()
