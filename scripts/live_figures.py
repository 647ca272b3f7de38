"""The live session's real-time figures, and the docs' picture of its page (docs/live.md).

Runs ``examples/panda_live.toml`` live (the loop spinning, the collector frozen: what
``virtualarm live`` does) for ``--seconds`` with no page open, then again with the page open in
headless Chromium (software WebGL on a machine without a GPU), drags the hand's target once
and saves a screenshot of the page to ``--png``. Prints one JSON line per run: the page's
real-time figures (achieved rate [Hz], the step's latency percentiles [us], missed deadlines).

    python scripts/live_figures.py --seconds 60 --png docs/live.png
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np

from virtualarm_pin.live.page import screen_point
from virtualarm_pin.live.session import LiveSession
from virtualarm_pin.scenario import Scenario

SCENARIO = Path(__file__).resolve().parent.parent / "examples" / "panda_live.toml"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]
WIDTH, HEIGHT = 1100, 720


def figures(session: LiveSession, seconds: float, label: str) -> dict:
    """The session's figures after ``seconds`` of wall time."""
    time.sleep(seconds)
    row = {"run": label, "seconds": seconds, "load": round(os.getloadavg()[0], 2), **session.last["figures"]}
    print(json.dumps(row), flush=True)
    return row


def with_page(seconds: float, png: Path, **options: object) -> None:
    """The session with the page open: a drag on the hand's target, the figures, a screenshot."""
    from playwright.sync_api import sync_playwright

    session = LiveSession(Scenario.load(SCENARIO), announce=lambda line: None, **options)  # type: ignore[arg-type]
    with session, sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=shutil.which("chromium"), args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": WIDTH, "height": HEIGHT})
        page.goto(session.url)
        time.sleep(30)  # meshes, shaders
        camera = next(iter(session.page.server.get_clients().values())).camera
        start = np.array(session.handle("hand").position)
        grab = start + 0.6 * session.page.scale * np.array([0.0, 1.0, 0.0])
        end = grab + np.array([0.0, 0.2, 0.0])
        a, b = (np.array(screen_point(camera, p, WIDTH, HEIGHT)) for p in (grab, end))
        page.mouse.move(*a)
        page.mouse.down()
        for k in range(1, 21):
            page.mouse.move(*(a + (b - a) * k / 20))
        page.mouse.up()
        row = figures(session, seconds, f"page open (headless Chromium, software WebGL), {options}")
        page.mouse.move(5, HEIGHT - 5)
        for close in page.locator(".mantine-Notification-closeButton").all():  # "software WebGL"
            close.click()
        time.sleep(2)
        page.screenshot(path=str(png))
        browser.close()
    print(f"wrote {png}; {row['misses']} missed deadlines")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="[s] of each run")
    parser.add_argument("--png", type=Path, default=Path("docs/live.png"), help="the page's picture")
    parser.add_argument("--geometry", default="visual", help="what the page draws of the robot")
    parser.add_argument("--fps", type=float, default=30.0, help="page redraws per second")
    parser.add_argument("--page-only", action="store_true", help="only the run with the page open")
    args = parser.parse_args()
    if not args.page_only:
        with LiveSession(Scenario.load(SCENARIO), announce=lambda line: None) as session:
            figures(session, args.seconds, "no page open")
    with_page(args.seconds, args.png, geometry=args.geometry, fps=args.fps)


if __name__ == "__main__":
    main()
