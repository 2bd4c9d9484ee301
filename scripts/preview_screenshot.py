"""The README's picture of `sdfc preview`: the page in headless Chromium (SwiftShader), with a
param moved off its default and the overlays shown.

Run: .venv/bin/python scripts/preview_screenshot.py [-o spec/preview.png] [FILE]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
import preview_harness as H  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("file", nargs="?", default=str(ROOT / "examples/hello.sdf"))
    ap.add_argument("-o", "--output", default=str(ROOT / "spec/preview.png"))
    args = ap.parse_args()
    s = H.Server(Path(args.file).relative_to(ROOT) if Path(args.file).is_absolute() else args.file, cwd=ROOT)
    try:
        with H.browser() as b:
            page = b.new_page(viewport={"width": 980, "height": 560})
            page.goto(s.url)
            H.wait_frame(page, 0, timeout=300)
            page.select_option("#scale", "1")
            st = H.state(page)
            page.locator('input[type=range][data-param="period"]').evaluate(
                "el => { el.value = 0.3; el.dispatchEvent(new Event('input')); }")
            H.wait_frame(page, st["frames"], timeout=300)
            time.sleep(1.0)  # the full-size frame and its statistics
            page.screenshot(path=args.output)
    finally:
        s.stop()
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
