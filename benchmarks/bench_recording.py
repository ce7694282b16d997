"""What the run recording (``run.mcap``, :mod:`rbfm_sdk.runtime.recording`) costs the 50 Hz
loop: the same real-time loop with and without it, alternating, in one invocation.

    python benchmarks/bench_recording.py                      # 2 × 20 s of each, MuJoCo
    python benchmarks/bench_recording.py --duration 60 --repeats 3 --hal mock
    python benchmarks/bench_recording.py --lockstep --hal mock --repeats 3   # the worst case

Models: the fixture pass-through tracker and extrapolating planner (tests/fixtures; the
planner in its own process), so that the tick is cheap and the recording's share visible.
The emulator runs in its own process as in ``rbfm-sdk run``. Per variant, over the ticks
after the first second: tick compute p50/p99 (ms, the tick's work up to the telemetry row),
``record()`` p50/p99 (µs: the row into the recorder's arrays and, with the recording, its
enqueue), the two together per tick, lateness p50/p99 (ms), deadline misses, rows written /
dropped by the writer. "Without" runs the same runtime with ``start_recording`` turned into
a no-op (the end-of-run files are written after the loop either way). "With view" is
"with run.mcap" plus the browser view (``rbfm-sdk run --view``: a viser server on a free
loopback port and :class:`~rbfm_sdk.view.app.LiveView` on the recorder; with ``--browser``
a headless Chromium has the page open during those runs, its software WebGL on the same
CPUs — what a browser on the robot's computer costs, not the view's code; without it the
view poses the robot and sends it to no one). Target: the recording costs ≤ 0.2 ms p99 per
tick. ``--stale-s`` raises the stale-state limit (default
1 s; shipped 0.1 s), and with it the planner timeout (×5) and the starvation damping (×10),
so that a loaded machine's hiccups do not end a run in damping before it is measured (on
the loaded 2-core machine a run with the shipped limits damped at 4 s: the planner process,
pinned beside the emulator and other work, missed its 1 s reply timeout).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")

from rbfm_sdk.config import load_robot_config  # noqa: E402
from rbfm_sdk.runtime.replan import ReplanConfig  # noqa: E402
from rbfm_sdk.runtime.runner import RunConfig, Runtime  # noqa: E402
from rbfm_sdk.runtime.safety import SupervisorConfig  # noqa: E402
from rbfm_sdk.runtime.telemetry import RunRecorder  # noqa: E402
from tests.fixtures.models import write_fixture_models  # noqa: E402

VARIANTS = ("without", "with run.mcap", "with view")


def one_run(cfg: RunConfig, models: Any, robot: Any, record_mcap: bool,
            page: Any = None) -> dict[str, Any]:
    start = RunRecorder.start_recording
    if not record_mcap:
        RunRecorder.start_recording = lambda self, *a, **k: None  # type: ignore[method-assign]
    view = None
    try:
        with Runtime(cfg, models, robot=robot) as rt:
            if page is not None:
                from rbfm_sdk.view.app import LiveView

                view = LiveView(page)
                view.attach(rt)
            rec = rt.recorder
            record = rec.record
            took: list[float] = []

            def timed(**kw: Any) -> None:
                t = time.perf_counter()
                record(**kw)
                took.append(time.perf_counter() - t)

            rec.record = timed  # type: ignore[method-assign]
            s = rt.run()
    finally:
        RunRecorder.start_recording = start  # type: ignore[method-assign]
        stats = view.close() if view is not None else None
    a = rec.arrays()
    skip = int(1.0 / robot.control_dt_s)
    rec_s = np.asarray(took[skip:])
    return {"compute_s": a["compute_s"][skip:], "lateness_s": a["lateness_s"][skip:],
            "record_s": rec_s, "total_s": a["compute_s"][skip:] + rec_s,
            "misses": s["deadline_misses"], "ticks": s["ticks"], "final": s["final_mode"],
            "recording": s.get("recording"), "view": stats}


def pct(v: np.ndarray, q: float, scale: float) -> str:
    return "-" if len(v) == 0 else f"{scale * float(np.percentile(v, q)):.3f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="seconds per run")
    ap.add_argument("--repeats", type=int, default=2, help="runs of each variant")
    ap.add_argument("--hal", default="mujoco", choices=("mujoco", "mock"))
    ap.add_argument("--lockstep", action="store_true",
                    help="ticks back to back (the writer thread then competes with every "
                         "tick for the interpreter lock: the worst case; lateness is 0)")
    ap.add_argument("--stale-s", type=float, default=1.0,
                    help="stale-state limit of the robot config (shipped: 0.1 s)")
    ap.add_argument("--browser", action="store_true",
                    help="with view: a headless Chromium has the page open (software WebGL)")
    ap.add_argument("--no-view", action="store_true", help="leave the view variant out")
    ap.add_argument("--out", default="/tmp/rbfm_bench_recording")
    args = ap.parse_args()
    variants = VARIANTS[:2] if args.no_view else VARIANTS
    robot = load_robot_config()
    robot = dataclasses.replace(robot, safety=dataclasses.replace(
        robot.safety, stale_state_s=args.stale_s))
    out = Path(args.out)
    models = write_fixture_models(out / "fixture_models", robot)
    runs: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
    page = browser = None
    if not args.no_view:
        from rbfm_sdk.view.app import ViewPage

        page = ViewPage(robot, 0, title="bench_recording")
    for r in range(args.repeats):
        for v in variants:
            if v == "with view" and args.browser:
                browser = _open_browser(page)
            cfg = RunConfig(hal=args.hal, lockstep=args.lockstep, duration_s=args.duration,
                            text="wave right hand", out_dir=str(out / f"run_{r}_{v[:4]}"),
                            replan=ReplanConfig(timeout_s=args.stale_s * 5),
                            supervisor=SupervisorConfig(starvation_damping_s=args.stale_s * 10))
            try:
                res = one_run(cfg, models, robot, v != "without",
                              page if v == "with view" else None)
            finally:
                if browser is not None:
                    browser.close()
                    browser = None
            runs[v].append(res)
            drawn = "" if res["view"] is None else (
                f"; view drew {res['view'].frames_drawn} frames, dropped "
                f"{res['view'].frames_dropped}")
            print(f"  run {r} {v:<14} {res['ticks']} ticks, final {res['final']}, "
                  f"misses {res['misses']}; p99 compute {pct(res['compute_s'], 99, 1e3)} ms, "
                  f"record() {pct(res['record_s'], 99, 1e6)} µs, lateness "
                  f"{pct(res['lateness_s'], 99, 1e3)} ms{drawn}", flush=True)
    if page is not None:
        page.close()
    clock = "lockstep" if args.lockstep else "real time"
    print(f"\n{args.hal}, {clock}, {args.repeats} × {args.duration:g} s per variant "
          f"(alternating), ticks after the first second:")
    head = (f"{'variant':<15}{'compute p50/p99 ms':>20}{'record() p50/p99 µs':>22}"
            f"{'both p99 ms':>13}{'lateness p50/p99 ms':>21}{'misses':>8}{'written/dropped':>17}")
    print(head)
    p99: dict[str, float] = {}
    for v in variants:
        cat = {k: np.concatenate([x[k] for x in runs[v]])
               for k in ("compute_s", "lateness_s", "record_s", "total_s")}
        p99[v] = float(np.percentile(cat["total_s"], 99))
        recs = [x["recording"] for x in runs[v] if x["recording"]]
        wd = (f"{sum(x['ticks_written'] for x in recs)}/{sum(x['ticks_dropped'] for x in recs)}"
              if recs else "-")
        print(f"{v:<15}{pct(cat['compute_s'], 50, 1e3):>10} / {pct(cat['compute_s'], 99, 1e3):<7}"
              f"{pct(cat['record_s'], 50, 1e6):>12} / {pct(cat['record_s'], 99, 1e6):<7}"
              f"{pct(cat['total_s'], 99, 1e3):>13}"
              f"{pct(cat['lateness_s'], 50, 1e3):>11} / {pct(cat['lateness_s'], 99, 1e3):<7}"
              f"{sum(x['misses'] for x in runs[v]):>8}{wd:>17}")
    print(f"recording's cost at p99 (compute + record(), per tick): "
          f"{1e3 * (p99[VARIANTS[1]] - p99[VARIANTS[0]]):+.3f} ms (target ≤ 0.2 ms)")
    if "with view" in p99:
        where = "a headless Chromium drawing it" if args.browser else "no browser connected"
        print(f"the view's cost at p99 on top of the recording ({where}): "
              f"{1e3 * (p99['with view'] - p99[VARIANTS[1]]):+.3f} ms")
    return 0


def _open_browser(page: Any) -> Any:
    """Headless Chromium on the page, once it is connected (its first camera message)."""
    from rbfm_sdk.view.screenshot import Browser

    browser = Browser()
    browser.open(page.url)
    deadline = time.monotonic() + 180.0
    while not page.server.get_clients() and time.monotonic() < deadline:
        time.sleep(0.5)
    print(f"  browser connected: {bool(page.server.get_clients())}", flush=True)
    return browser


if __name__ == "__main__":
    sys.exit(main())
