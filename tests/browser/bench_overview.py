"""Browser benchmark of the clinic overview (prints figures; not a test).

    .venv/bin/python -m tests.browser.bench_overview [--robots 20] [--seconds 15]

``--robots`` simulated robots publish samples and estimates at 2 kHz each (20 per frame,
every 10 ms) and their controller state once a second, over Zenoh (one client session per
robot, into the service's router, on loopback); the service (the real app: API, pages,
live hub, overview feed) sends the overview 50 times a second; chromium shows ``/robots``
with one tile and sparkline per robot. Reported: the page's fps (drawn frames with new
data, per 1 s window), the frames received, and how far the publishers fell behind.
"""

from __future__ import annotations

import argparse
import os
import statistics
import threading
import time

import numpy as np


def _publisher(endpoint: str, robot_ids: list[str], stop: threading.Event, late: list) -> None:
    """Every robot of ``robot_ids`` on one session, in one thread (2 kHz each)."""
    from estimation.sim.controller import ControllerState
    from server.live import wire
    from server.live.robot import controller as wc
    from server.live.transport import zenoh_config

    session = zenoh_config.open_session("client", connect=[endpoint], lab_bench=True)
    pubs = {rid: (session.declare_publisher(wire.key(wire.SAMPLES_KEY, rid)),
                  session.declare_publisher(wire.key(wire.ESTIMATES_KEY, rid)),
                  session.declare_publisher(wc.CONTROLLER_KEY.format(robot_id=rid)),
                  session.liveliness().declare_token(wire.key(wire.ALIVE_KEY, rid)))
            for rid in robot_ids}
    n, dt, seq = 20, 0.0005, 0
    t0 = time.time()
    next_state = 0.0
    worst = 0.0
    try:
        while not stop.is_set():
            t = t0 + (seq + np.arange(n)) * dt
            wait = t[-1] - time.time()
            if wait > 0:
                time.sleep(wait)
            else:
                worst = max(worst, -wait)
            for i, (rid, (ps, pe, pc, _)) in enumerate(pubs.items()):
                w = 2 * np.pi * (0.25 + 0.02 * i)
                theta = 0.2 * np.sin(w * t)
                act = (2 + i % 5) * np.sin(w * t + 0.5)
                ps.put(wire.encode_samples(seq, t, theta, 0.2 * w * np.cos(w * t),
                                           5 * np.sin(w * t + 0.3), 0.17 * np.sin(w * t),
                                           act - 30 * theta))
                pe.put(wire.encode_estimates(seq, t, act - 30 * theta, -30 * theta, act, 0.4))
                if time.time() >= next_state:
                    pc.put(wc.controller_message(rid, ControllerState(
                        0, 0.0, ("passive", "active-1", "active-2", "active-3")[i % 4],
                        30.0 + 10 * (i % 4), 5.0, None, "bench"), True))
            if time.time() >= next_state:
                next_state = time.time() + 1.0
            seq += n
    finally:
        late.append(worst)
        for _, _, _, token in pubs.values():
            token.undeclare()
        session.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.browser.bench_overview",
                                description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=20, help="simulated robots (default 20)")
    p.add_argument("--seconds", type=float, default=15.0, help="measuring time (default 15)")
    p.add_argument("--settle", type=float, default=3.0, help="seconds before measuring")
    p.add_argument("--threads", type=int, default=2, help="publisher threads (default 2)")
    args = p.parse_args(argv)

    from playwright.sync_api import sync_playwright

    from server.dashboard.cookie_auth import COOKIE
    from tests.browser._stack import bench_app, launch

    robots = [f"bench-{i + 1:02d}" for i in range(args.robots)]
    load = os.getloadavg()[0]
    with bench_app() as (base, token, endpoint):
        stop = threading.Event()
        late: list = []
        k = max(1, args.threads)
        pubs = [threading.Thread(target=_publisher, args=(endpoint, robots[i::k], stop, late),
                                 daemon=True) for i in range(k)]
        for t in pubs:
            t.start()
        try:
            with sync_playwright() as pw:
                browser = launch(pw)
                ctx = browser.new_context(viewport={"width": 1500, "height": 1100},
                                          bypass_csp=True)   # the probes evaluate JS
                ctx.add_cookies([{"name": COOKIE, "value": token, "url": base}])
                page = ctx.new_page()
                page.add_init_script(f"sessionStorage.setItem('talus_token', '{token}')")
                page.goto(f"{base}/robots")
                page.wait_for_function(
                    f"window.__talus && Object.keys(window.__talus.robots).length >= "
                    f"{args.robots} && window.__talus.draws > 20", timeout=60000)
                time.sleep(args.settle)
                d0 = page.evaluate("window.__talus.draws")
                f0 = page.evaluate("window.__talus.frames")
                fps = []
                t_start = time.monotonic()
                while time.monotonic() - t_start < args.seconds:
                    time.sleep(1.0)
                    fps.append(page.evaluate("window.__talus.fps"))
                elapsed = time.monotonic() - t_start
                draws = page.evaluate("window.__talus.draws") - d0
                frames = page.evaluate("window.__talus.frames") - f0
                tiles = page.evaluate("document.querySelectorAll('.tile').length")
                cost = page.evaluate("[window.__talus.updateMs, window.__talus.drawMs]")
                points = page.evaluate("Math.min(...Object.values(window.__talus.robots)"
                                       ".map(r => r.points))")
                browser.close()
        finally:
            stop.set()
            for t in pubs:
                t.join(timeout=3)

    print(f"load average before the run: {load:.1f} on {os.cpu_count()} cores")
    print(f"clinic overview, {args.robots} robots at 2 kHz (samples + estimates + controller "
          f"state) over Zenoh, {args.seconds:g} s")
    print(f"  tiles on the page: {tiles}; sparkline points of the emptiest: {points}")
    print(f"  overview frames received: {frames} ({frames / elapsed:.1f}/s)")
    print(f"  fps (drawn frames with new data): mean {draws / elapsed:.1f}, "
          f"median of 1 s windows {statistics.median(fps):.1f}, min {min(fps):.1f}")
    print(f"  page script per frame (moving average): JSON to tiles {cost[0]:.2f} ms, "
          f"sparklines {cost[1]:.2f} ms")
    print(f"  publishers' worst lateness: {max(late) * 1e3 if late else float('nan'):.0f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
