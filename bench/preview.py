"""`sdfc preview` in headless Chromium's WebGL2 (SwiftShader, on the CPU): per example, the time from
starting the server to the first frame, the frame time (median of 7 redraws of the same view),
the time from a save to the new frame, against `sdfc render` (OpenCL) of the same view and size
in the same run. Needs Chromium and Playwright (tests/preview_harness.py).

    .venv/bin/python bench/preview.py [--size 512x384] [--markdown] [FILE...]   (default: the dataset)
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
import preview_harness as H  # noqa: E402

from sdflang import load  # noqa: E402
from sdflang import render as R  # noqa: E402


def measure(b, path: Path, size: tuple[int, int]) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        model = Path(tmp) / path.name
        H.write(model, path.read_text())
        t0 = time.perf_counter()
        s = H.Server(model)
        try:
            page = H.open_page(b, s, size=f"{size[0]}x{size[1]}", timeout=600)
            first = time.perf_counter() - t0
            frames = sorted(H.frame_times(page, 7))
            st = H.state(page)
            t1 = time.perf_counter()
            H.write(model, path.read_text() + "\n// saved\n")
            H.wait_frame(page, st["frames"], version=st["version"] + 1, timeout=600)
            save = time.perf_counter() - t1
            page.close()
        finally:
            s.stop()
    opts = R.RenderOptions(width=size[0], height=size[1])
    prog = load(path)
    R.render(prog, None, {}, opts, progress=False)  # (the kernel's build, cached)
    kernel = statistics.median(R.render(prog, None, {}, opts, progress=False).stats["kernel_ms"] for _ in range(3))
    return {"first_s": first, "frame_ms": statistics.median(frames), "save_s": save, "render_ms": kernel}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--size", default="512x384")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    w, _, h = args.size.partition("x")
    size = (int(w), int(h))
    files = args.files or sorted((ROOT / "examples/dataset").glob("*.sdf"))
    rows = []
    with H.browser() as b:
        for f in files:
            m = measure(b, f, size)
            rows.append((f, m))
            if not args.markdown:
                print(f"{f.name}: first frame {m['first_s']:.1f} s, frame {m['frame_ms']:.0f} ms, save to frame "
                      f"{m['save_s']:.2f} s; sdfc render {m['render_ms']:.0f} ms", flush=True)
    if args.markdown:
        print(f"{size[0]}x{size[1]} pixels; {platform.processor() or platform.machine()}, {len(__import__('os').sched_getaffinity(0))} cores")
        print("\n| example | first frame s | frame ms (SwiftShader) | save to new frame s | `sdfc render` kernel ms (PoCL) | ratio |")
        print("|---|---:|---:|---:|---:|---:|")
        for f, m in rows:
            print(f"| `{f.relative_to(ROOT / 'examples')}` | {m['first_s']:.1f} | {m['frame_ms']:.0f} | {m['save_s']:.2f} | "
                  f"{m['render_ms']:.0f} | {m['frame_ms'] / m['render_ms']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
