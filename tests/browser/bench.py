"""Browser benchmark of the live monitor (prints figures; not a test).

    .venv/bin/python -m tests.browser.bench [--seconds 15] [--with-3d]

A publisher sends samples and estimates at 2 kHz (20 per frame, every 10 ms) over Zenoh
(a client session into the service's router, both on loopback), with ``t_s`` the wall
clock at which each sample is made. The service (the real app: API, pages, live hub)
decimates them to the browser at 50 frames/s; chromium shows the live monitor with its
four plots. Reported:

- fps: the page's drawn frames per second (requestAnimationFrame draws that had new data);
- delay: from a sample's publication to the first screen frame that shows it, for the
  last sample of each 10 ms bucket (published with its frame, about at the bucket's end)
  and for the first one (which also waits for its bucket to close), p50 and p95.
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time

import numpy as np


def _publisher(endpoint: str, robot_id: str, stop: threading.Event) -> None:
    from server.live import wire
    from server.live.transport import zenoh_config

    session = zenoh_config.open_session("client", connect=[endpoint], lab_bench=True)
    pub_s = session.declare_publisher(wire.key(wire.SAMPLES_KEY, robot_id))
    pub_e = session.declare_publisher(wire.key(wire.ESTIMATES_KEY, robot_id))
    token = session.liveliness().declare_token(wire.key(wire.ALIVE_KEY, robot_id))
    n, dt, seq = 20, 0.0005, 0
    t0 = time.time()
    try:
        while not stop.is_set():
            t = t0 + (seq + np.arange(n)) * dt
            wait = t[-1] - time.time()
            if wait > 0:
                time.sleep(wait)
            w = 2 * np.pi * 0.5
            theta = 0.3 * np.sin(w * t)
            pub_s.put(wire.encode_samples(seq, t, theta, 0.3 * w * np.cos(w * t),
                                          5 * np.sin(w * t + 0.3), 0.35 * np.sin(w * t),
                                          4 * np.sin(w * t)))
            pub_e.put(wire.encode_estimates(seq, t, 4 * np.sin(w * t), -1.2 * theta,
                                            4 * np.sin(w * t) + 1.2 * theta, 0.2))
            seq += n
    finally:
        token.undeclare()
        session.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.browser.bench", description=__doc__)
    p.add_argument("--seconds", type=float, default=15.0, help="measuring time (default 15)")
    p.add_argument("--with-3d", action="store_true", help="keep the 3D view on the page")
    p.add_argument("--settle", type=float, default=3.0,
                   help="seconds between page load and measuring (default 3)")
    args = p.parse_args(argv)

    from playwright.sync_api import sync_playwright

    from server.dashboard.cookie_auth import COOKIE
    from server.dashboard.live_feed import BUCKET_S
    from tests.browser._stack import bench_app, launch

    robot = "bench-1"
    load = os.getloadavg()[0]
    with bench_app() as (base, token, endpoint):
        stop = threading.Event()
        pub = threading.Thread(target=_publisher, args=(endpoint, robot, stop), daemon=True)
        pub.start()
        try:
            with sync_playwright() as pw:
                browser = launch(pw)
                ctx = browser.new_context(viewport={"width": 1500, "height": 1100},
                                          bypass_csp=True)   # the probes evaluate JS
                ctx.add_cookies([{"name": COOKIE, "value": token, "url": base}])
                page = ctx.new_page()
                page.add_init_script(f"sessionStorage.setItem('talus_token', '{token}')")
                view = "?view3d=1" if args.with_3d else "?view3d=0"
                page.goto(f"{base}/live/{robot}{view}")
                page.wait_for_function("window.__talus && window.__talus.draws > 20",
                                       timeout=30000)
                if args.with_3d:   # the 3D client loads its scene and compiles shaders
                    page.frame_locator("#viewer").locator("canvas").first.wait_for(
                        timeout=60000)
                time.sleep(args.settle)
                page.evaluate("window.__talus.lags = []")
                d0 = page.evaluate("window.__talus.draws")
                fps = []
                t_start = time.monotonic()
                while time.monotonic() - t_start < args.seconds:
                    time.sleep(1.0)
                    fps.append(page.evaluate("window.__talus.fps"))
                draws = page.evaluate("window.__talus.draws") - d0
                elapsed = time.monotonic() - t_start
                lags = page.evaluate("window.__talus.lags")
                frames = page.evaluate("window.__talus.frames")
                browser.close()
        finally:
            stop.set()
            pub.join(timeout=2)

    last = np.array([wall - (b + BUCKET_S) for b, wall in lags]) * 1000
    first = np.array([wall - b for b, wall in lags]) * 1000
    q = lambda a, p: float(np.percentile(a, p)) if a.size else float("nan")  # noqa: E731
    print(f"load average before the run: {load:.1f} on {os.cpu_count()} cores")
    print(f"live monitor, four plots, 2 kHz samples + 2 kHz estimates over Zenoh, "
          f"3D view {'on' if args.with_3d else 'off'}, {args.seconds:g} s")
    print(f"  frames received from the server: {frames}")
    print(f"  fps (drawn frames with new data): mean {draws / elapsed:.1f}, "
          f"median of 1 s windows {statistics.median(fps):.1f}, min {min(fps):.1f}")
    print(f"  delay publication -> on screen, last sample of a bucket: "
          f"p50 {q(last, 50):.0f} ms, p95 {q(last, 95):.0f} ms ({last.size} buckets)")
    print(f"  delay publication -> on screen, first sample of a bucket: "
          f"p50 {q(first, 50):.0f} ms, p95 {q(first, 95):.0f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
