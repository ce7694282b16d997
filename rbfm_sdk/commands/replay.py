"""``rbfm-sdk replay``: re-run a recorded run from its ``run.mcap`` and compare it tick by tick.

    rbfm-sdk replay runs/20261217-231500                 # into runs/20261217-231500/replay
    rbfm-sdk replay runs/20261217-231500 --out /tmp/replayed

The configuration, the bundle (checked against its recorded sha256) and the live commands
(re-applied at the ticks they were applied at) come from the recording; the replay runs in
lockstep through the same runtime as ``rbfm-sdk run`` (:mod:`rbfm_sdk.runtime.replay`).
"""

from __future__ import annotations

import argparse

HELP = ("re-run a recorded run from its run.mcap (config, bundle, live commands at their "
        "ticks) in lockstep and compare its per-tick states with the recording")

EPILOG = """\
exit status: 0 when the replay of a lockstep run is bit-identical to the recording
(measured states and command_q, every recorded tick); 1 when it differs (the summary and
replay.json give the largest absolute difference and the first differing tick); 2 on an
error (no run.mcap, a changed or missing bundle file, a recorded config this version does
not know). A real-time run is replayed in lockstep with its inputs at their recorded ticks:
its differences measure the run's sensitivity to timing, not a replay fault, and the exit
status is 0. A recording cut short is replayed and compared up to its last recorded tick.
Writes the replayed run directory (default RUN_DIR/replay) with replay.json in it."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = EPILOG
    parser.add_argument("run_dir", metavar="RUN_DIR", help="run directory holding run.mcap")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="replayed run directory (default: RUN_DIR/replay)")
    parser.add_argument("--bundle", default=None, metavar="DIR",
                        help="where the run's bundle is now (default: where it was); its "
                             "files must hash as recorded")


def run(args: argparse.Namespace) -> int:
    from rbfm_sdk.runtime.replay import REPLAY_JSON, replay_run

    r = replay_run(args.run_dir, args.out, bundle=args.bundle)
    c = r["comparison"]
    rec = r["recording"]
    state = "complete" if rec["complete"] else f"cut short ({rec['truncated']})"
    print(f"replay: {args.run_dir}/run.mcap ({r['recorded_mode']} run, recording {state})")
    if r["bundle"] is not None:
        b = r["bundle"]
        print(f"  bundle {b['path']}: manifest and {len(b['files_checked'])} files as "
              f"recorded; engine {b['engine']}")
    print(f"  re-applied {len(r['inputs']['commands_reapplied'])} command(s) at their "
          f"recorded ticks; commands at the recorded ticks: "
          f"{'yes' if c['commands_at_recorded_ticks'] else 'NO'}")
    print(f"  compared {c['ticks_compared']} ticks (recorded {c['ticks_recorded']}, replayed "
          f"{c['ticks_replayed']}); max |diff| measured {c['measured']['max_abs_diff']:.3g}, "
          f"command_q {c['command_q']['max_abs_diff']:.3g}; first differing tick "
          f"{'-' if c['first_diff_tick'] is None else c['first_diff_tick']}")
    print(f"  {r['verdict']}")
    for note in r["notes"]:
        print(f"  note: {note}")
    print(f"  wrote {r['replay_dir']} ({REPLAY_JSON}, ticks.npz, events.jsonl, summary.json,"
          f" run.mcap)")
    return int(r["exit_code"])
