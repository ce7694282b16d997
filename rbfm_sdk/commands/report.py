"""``rbfm-sdk report``: a run directory's end-of-run files rebuilt from its ``run.mcap``.

    rbfm-sdk report runs/20261217-231500       # ticks.npz, events.jsonl, summary.json, timing.png
    rbfm-sdk report runs/20261217-231500 --out /tmp/rebuilt

Also from a recording cut short (a SIGKILL, a power loss): everything up to its last flushed
chunk (:func:`rbfm_sdk.runtime.telemetry.rebuild_run_dir`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ("rebuild a run directory's ticks.npz, events.jsonl, summary.json and timing.png "
        "from its run.mcap (also a recording cut short)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", help="run directory holding run.mcap")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="write the rebuilt files here (default: RUN_DIR)")
    parser.add_argument("--no-plot", action="store_true", help="skip timing.png")


def run(args: argparse.Namespace) -> int:
    from rbfm_sdk.runtime.telemetry import rebuild_run_dir

    out = Path(args.out) if args.out else Path(args.run_dir)
    s = rebuild_run_dir(args.run_dir, out, plot=not args.no_plot)
    r = s["recording"]
    state = ("complete" if r["complete"] else f"cut short ({r['truncated']})")
    lat = s["lateness_ms"]
    print(f"report: {args.run_dir}/run.mcap {state}")
    print(f"  {s['ticks']} ticks ({s['duration_s']} s), {r['events_read']} events; rows "
          f"missing {r['rows_missing']}; dropped while recording "
          f"{r.get('ticks_dropped', '-')} ticks, {r.get('events_dropped', '-')} events")
    print(f"  final mode {s.get('final_mode', '-')}; lateness p99 {lat['p99']} ms; replans "
          f"{s['replans']}; faults {s['faults']} {s['fault_kinds']}")
    print(f"  wrote {out}/ticks.npz, events.jsonl, summary.json"
          + ("" if args.no_plot or not s["ticks"] else ", timing.png"))
    return 0
