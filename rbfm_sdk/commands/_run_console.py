"""What ``rbfm-sdk run`` prints: the live status line (real time) and the summary at the end
(timing, faults, placement and scheduling, the tick profile, reaching)."""

from __future__ import annotations

import sys
import textwrap
import threading
import time
from typing import Any


class StatusLine:
    """Prints the loop's status on stderr twice a second (a thread: not on the 50 Hz path)."""

    def __init__(self, rt: Any) -> None:
        self._rt = rt
        self._stop = threading.Event()
        self._tty = sys.stderr.isatty()
        self._thread = threading.Thread(target=self._main, daemon=True)
        self._thread.start()

    def _main(self) -> None:
        last = 0.0
        while not self._stop.wait(0.5):
            loop = self._rt.loop
            if loop is None or loop.tick < 0:
                continue
            s = loop.status()
            line = (f"[{s.run_time_s:7.1f} s] {s.mode:<8} tick {s.tick:6d}  buffer {s.remaining:3d}"
                    f"  replans {s.replans:4d}  misses {s.misses:3d}  late {s.lateness_ms:5.2f} ms"
                    f"  faults {s.faults}  text {s.text!r}")
            if self._tty:
                print("\r" + line, end="", file=sys.stderr, flush=True)
            elif time.monotonic() - last > 5.0:
                print(line, file=sys.stderr, flush=True)
                last = time.monotonic()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        if self._tty:
            print(file=sys.stderr)


def print_summary(s: dict[str, Any], out_dir: str | None) -> None:
    lat, plan, drop = s["lateness_ms"], s["planner_latency_ms"], s["frames_dropped"]

    def f(v: Any) -> str:
        return "-" if v is None else f"{v:.2f}"

    print(f"run: {s['ticks']} ticks ({s['duration_s']} s), final mode {s.get('final_mode')}")
    print(f"  deadline misses {s.get('deadline_misses')}  (skipped ticks "
          f"{s.get('skipped_ticks')}); lateness p50 {f(lat['p50'])} / p99 {f(lat['p99'])} / "
          f"max {f(lat['max'])} ms")
    print(f"  replans {s['replans']}; planner latency p50 {f(plan['p50'])} / p99 "
          f"{f(plan['p99'])} ms; frames dropped per replan {f(drop['per_replan_mean'])} "
          f"(max {drop['per_replan_max']})")
    print(f"  faults {s['faults']} {s['fault_kinds']}; falls {s['falls']}; planner failures "
          f"{s['planner_failures']}; starvations {s['starvations']}")
    if s.get("emulator") in ("process", "thread"):
        where = s.get("placement") or {}
        helpers = where.get("loop_process_threads") or {}
        pins = (", ".join(f"{k} on CPU {v}" for k, v in where.items()
                          if k in ("loop", "emulator", "planner"))
                + (f" ({len(helpers)} other threads of the loop's process on CPU "
                   f"{next(iter(helpers.values()))})" if helpers else "")
                if where.get("pinned") else f"not pinned ({where.get('reason')})")
        kind = ("its own process" if s["emulator"] == "process"
                else "a thread of the loop's process")
        print(f"  emulator physics in {kind}; {pins}")
    if s.get("scheduling"):
        sched = s["scheduling"]
        print("  scheduling: " + ", ".join(f"{k} {v}" for k, v in sched.items()) + (
            " (the loop runs at normal priority: give the user CAP_SYS_NICE or an rtprio "
            "limit, see the README)" if sched["loop"].startswith("refused") else ""))
    if s.get("reaching"):
        _print_reaching(s["reaching"])
    if out_dir:
        print(f"  run directory: {out_dir}")


def print_profile(s: dict[str, Any]) -> None:
    """The tick stages (ms; share of the period at p99) and the start-up stages (s)."""
    p = s["profile"]

    def ms(v: float | None) -> str:
        return f"{'-':>7}" if v is None else f"{v:7.3f}"

    def row(name: str, st: dict[str, Any]) -> str:
        pct = "-" if st["p99_period_pct"] is None else f"{st['p99_period_pct']:.1f}%"
        return (f"    {name:<14}{ms(st['p50'])} {ms(st['p99'])} {ms(st['max'])} {pct:>8}"
                f" {st['ticks']:6d}")

    print(f"  tick profile ({p['ticks']} ticks, {p['clock']}; ms, p99 as a share of the "
          f"{p['period_ms']:g} ms period; each stage over the ticks it ran in):")
    print(f"    {'stage':<14}{'p50':>7} {'p99':>7} {'max':>7} {'p99/T':>8} {'ticks':>6}")
    for name, st in p["stages_ms"].items():
        print(row(name, st))
    print(row("tick total", p["tick_ms"]))
    for name, note in p.get("notes", {}).items():
        print(textwrap.fill(f"{name}: {note}", width=96, initial_indent="    ",
                            subsequent_indent="      "))
    _print_startup("start-up (s)", s["startup_s"])
    if s.get("planner_startup_s"):
        _print_startup("planner worker start-up (s, in parallel; planner_wait is what the "
                       "loop waited)", s["planner_startup_s"])
    if s.get("active_after_s") is not None:
        print(f"  ACTIVE {s['active_after_s']:.2f} s of run time after the first tick "
              f"(ramp and hold)")


def _print_startup(title: str, stages: dict[str, float]) -> None:
    print(f"  {title}: " + ", ".join(f"{k} {v:.3f}" for k, v in stages.items()))


def _print_reaching(r: dict[str, Any]) -> None:
    print(f"  reaching {r['target']} (localisation {r['localization']}): ", end="")
    if not r["scored"]:
        print(f"not scored ({r['reason']})")
    else:
        first = "never" if r["first_reach_s"] is None else f"first at {r['first_reach_s']:.2f} s"
        print(f"{'SUCCESS' if r['success'] else 'no success'} (within {r['radius_m']} m by "
              f"{r['within_s']} s); {first}, {r['time_within_s']:.2f} s of "
              f"{r['scored_s']:.2f} s within; mean distance {r['mean_distance_m']:.3f} m")
    if r.get("root_error_rms_m") is not None:
        tgt = r["target_error_rms_m"]
        print(f"  localisation: pelvis RMS {1e3 * r['root_error_rms_m']:.1f} mm, target RMS "
              f"{'-' if tgt is None else f'{1e3 * tgt:.1f}'} mm; target lost "
              f"{r['target_lost_s']:.2f} s; requests with a target "
              f"{r['requests_with_target']}/{r['requests']}")
    for loss in r["losses"]:
        print(f"  stream lost {loss['start_s']:.2f}-{loss['end_s']:.2f} s: max joint step "
              f"{loss['max_joint_step_rad']} rad (elsewhere max "
              f"{loss['max_joint_step_elsewhere_rad']}), target requested again at "
              f"{loss['first_request_with_target_s']} s")
