"""Reach a moving target with global localisation (paper §3.2, appendix "Global Localization").

The runtime with a :class:`~rbfm_sdk.runtime.reaching.ReachingConfig`: a scripted target
(a circle around the start by default) seen through emulated mocap trackers, whose filtered
pelvis pose replaces the emulator's ground truth in the loop and whose filtered hand position
is the target of every planner request (moved into that replan's heading frame). A 1 s
dropout of both trackers shows reaching pausing (text-only requests) and resuming.

    python examples/reach_moving_target.py                        # lockstep, the demo bundle
    python examples/reach_moving_target.py --bundle DIR --target figure8:size=0.8,period=16
    python examples/reach_moving_target.py --realtime             # trackers over loopback TCP
    RBFM_POSE_TOKEN=... python examples/reach_moving_target.py --realtime \\
        --localization tcp:192.168.1.20:7301                      # a real pose stream

The planner runs in its own *spawned* process: keep the entry point under
``if __name__ == "__main__":`` (spawn re-imports this module in the child).
"""

from __future__ import annotations

import argparse

from rbfm_sdk.localization.emulator import Dropout
from rbfm_sdk.runtime.reaching import ReachingConfig
from rbfm_sdk.runtime.runner import RunConfig, Runtime, resolve_bundle


def report(rt: Runtime) -> None:
    """A status line from the loop's thread (between two ticks)."""
    assert rt.loop is not None and rt.reach is not None and rt.backend is not None
    line = f"  [{rt.loop.clock.now_s():5.1f} s] {rt.loop.sup.mode.name:<8}"
    if rt.reach.loc is not None:
        st = rt.reach.loc.status(rt.backend.clock_s())
        line += (f" calibrated {st.calibrated}  pelvis stale {st.root_stale}  target stale "
                 f"{st.target_stale}  samples {st.used}  outliers gated {st.gated}")
    print(line)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default=None, help="bundle directory (default: the demo)")
    ap.add_argument("--target", default="circle:radius=1,period=20", help="target spec")
    ap.add_argument("--text", default="go and reach the target", help="text with the target")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--realtime", action="store_true", help="wall clock (default: lockstep)")
    ap.add_argument("--localization", default="emulated", help="emulated or tcp:HOST:PORT")
    ap.add_argument("--dropout-at", type=float, default=10.0, help="1 s tracker dropout (s)")
    args = ap.parse_args()

    reaching = ReachingConfig(target=args.target, localization=args.localization,
                              dropouts=(Dropout(start_s=args.dropout_at, duration_s=1.0),))
    config = RunConfig(hal="mujoco", lockstep=not args.realtime, duration_s=args.duration,
                       text=args.text, reaching=reaching, out_dir="runs/reach_example")
    with Runtime(config, resolve_bundle(args.bundle)) as rt:
        for t in range(0, int(args.duration), 2):
            rt.loop.at(float(t), lambda: report(rt))
        summary = rt.run()

    r = summary["reaching"]
    print(f"final mode {summary['final_mode']}, falls {summary['falls']}")
    if r["scored"]:
        print(f"reaching {r['target']}: success {r['success']} (palm within {r['radius_m']} m "
              f"by {r['within_s']} s), {r['time_within_s']:.1f} s within, mean distance "
              f"{r['mean_distance_m']:.3f} m")
    for loss in r["losses"]:
        print(f"stream lost {loss['start_s']:.2f}-{loss['end_s']:.2f} s: largest joint step "
              f"{loss['max_joint_step_rad']} rad (elsewhere {loss['max_joint_step_elsewhere_rad']}"
              f"), a target requested again at {loss['first_request_with_target_s']} s")
    print("run directory: runs/reach_example (summary.json, ticks.npz, reaching.npz)")


if __name__ == "__main__":
    main()
