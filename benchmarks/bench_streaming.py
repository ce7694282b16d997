"""Streaming commands in real time: ten texts the bundle has never seen, sent live.

Each run is ``rbfm-sdk run --hal mujoco --duration 30`` (real time, the demo bundle, a live
command channel on a free port) in a child process; this process sends the ten texts at
seeded random moments (at least 1.5 s apart, between 3 and 27 s after the run's set-up) with
``rbfm-sdk send``'s client and its default 2 s deadline. Per run it prints the run's
starvations, faults and planner failures, how many sends were answered (and accepted), and
for each text the planner's reaction: from the send to the first tick whose reference comes
from a plan of that command (``ticks.npz`` ``cmd_seq``, ``t_wall_s``). The baseline row is
the same texts taken from the table (``BundleModels.texts``: encoded before the run), so
the difference is what encoding live costs.

    python benchmarks/bench_streaming.py               # 3 runs + the baseline, ~4 min
    python benchmarks/bench_streaming.py --runs 1 --json docs/streaming.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

TEXTS = ("do a little cartwheel", "pretend to play the guitar", "salute the captain",
         "shake both fists in the air", "look over your left shoulder",
         "bow politely to the crowd", "stretch your arms wide open", "tap your head twice",
         "sway your hips from side to side", "point at the ceiling")
DURATION_S = 30.0
REACTION_MAX_S = 1.0


def _run_child(out_dir: str, texts: dict[str, np.ndarray] | None, q: Any) -> None:
    """The run (the loop's process): ``rbfm-sdk run --hal mujoco --duration 30`` as the CLI
    builds it, with a free port, telling the parent when its set-up is done."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dataclasses import replace

    from rbfm_sdk.runtime.profile import StartupTimer
    from rbfm_sdk.runtime.runner import RunConfig, Runtime, resolve_bundle

    models = resolve_bundle(None, preload_text=False)
    if texts is not None:
        models = replace(models, texts=texts)
    cfg = RunConfig(hal="mujoco", lockstep=False, duration_s=DURATION_S, port=0,
                    out_dir=out_dir)
    try:
        with Runtime(cfg, models, startup=StartupTimer()) as rt:
            assert rt.server is not None
            q.put(("ready", rt.server.port, time.monotonic(),
                   rt.recorder.meta.get("text_encoder")))
            summary = rt.run()
        q.put(("done", {k: summary.get(k) for k in (
            "starvations", "faults", "fault_kinds", "falls", "planner_failures",
            "deadline_misses", "commands_applied", "command_channel", "startup_s")}))
    except BaseException as exc:  # the parent reports it
        q.put(("error", f"{type(exc).__name__}: {exc}"))


def _moments(rng: random.Random, n: int) -> list[float]:
    while True:
        m = sorted(rng.uniform(3.0, DURATION_S - 3.0) for _ in range(n))
        if all(b - a >= 1.5 for a, b in zip(m, m[1:], strict=False)):
            return m


def one_run(label: str, seed: int, texts: dict[str, np.ndarray] | None,
            out_root: Path) -> dict[str, Any]:
    from rbfm_sdk.runtime.command_client import send_command

    out_dir = out_root / label
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    proc = ctx.Process(target=_run_child, args=(str(out_dir), texts, q), name=label)
    proc.start()
    msg = q.get(timeout=600)
    if msg[0] == "error":
        raise RuntimeError(msg[1])
    _, port, t_ready, text_encoder = msg
    rng = random.Random(seed)
    order = list(TEXTS)
    rng.shuffle(order)
    sends = []
    for text, at in zip(order, _moments(rng, len(order)), strict=True):
        time.sleep(max(0.0, t_ready + at - time.monotonic()))
        t0 = time.monotonic()
        try:
            answer = send_command({"text": text}, port=port)
        except Exception as exc:  # noqa: BLE001 - an unanswered send is a result
            answer = {"ok": False, "error": f"no answer: {exc}"}
        sends.append({"text": text, "at_s": round(at, 2), "sent_s": t0,
                      "answer_s": time.monotonic() - t0, "answer": answer})
    done = q.get(timeout=600)
    proc.join(30)
    if done[0] == "error":
        raise RuntimeError(done[1])
    summary = done[1]
    with np.load(out_dir / "ticks.npz") as z:
        cmd_seq, t_wall, ticks = z["cmd_seq"], z["t_wall_s"], z["tick"]
    events = [json.loads(line) for line in (out_dir / "events.jsonl").read_text().splitlines()]
    replans = [e for e in events if e["kind"] == "replan"]
    lat = np.array([e["latency_s"] for e in replans]) * 1e3
    summary["planner_latency_ms"] = {"p50": round(float(np.percentile(lat, 50)), 1),
                                     "p99": round(float(np.percentile(lat, 99)), 1),
                                     "max": round(float(lat.max()), 1)}
    starved = []
    for e in events:
        if e["kind"] == "starvation":  # what the planner was doing then, and the last send
            k = e["tick"]
            t = float(t_wall[np.searchsorted(ticks, k)])
            last = max((sd for sd in sends if sd["sent_s"] <= t), key=lambda sd: sd["sent_s"],
                       default=None)
            before = [r for r in replans if r["tick"] <= k + 40]
            starved.append({"tick": k, "since_last_send_s": None if last is None
                            else round(t - last["sent_s"], 2),
                            "replans_around": [{x: r[x] for x in ("tick", "k0", "latency_s",
                                                                  "compute_s", "cmd_seq")}
                                               for r in before[-3:]]})
    summary["starved"] = starved
    for s in sends:
        a = s["answer"]
        s["reaction_s"] = None
        if a.get("ok") and a.get("cmd_seq") is not None:
            hits = np.flatnonzero(cmd_seq >= a["cmd_seq"])
            if hits.size:
                s["reaction_s"] = float(t_wall[hits[0]] - s["sent_s"])
    return {"label": label, "seed": seed, "text_encoder": text_encoder, **summary,
            "sends": sends}


def _row(r: dict[str, Any]) -> str:
    reactions = [s["reaction_s"] for s in r["sends"]]
    answered = sum("no answer" not in str(s["answer"].get("error", "")) for s in r["sends"])
    ok = sum(bool(s["answer"].get("ok")) for s in r["sends"])
    got = [x for x in reactions if x is not None]
    worst = max(got) if got else float("nan")
    react = " ".join("-" if x is None else f"{x:.2f}" for x in reactions)
    ans = max(s["answer_s"] for s in r["sends"])
    errors = "".join(f"\n    {s['at_s']:5.2f} s {s['text']!r}: {s['answer'].get('error')}"
                     for s in r["sends"] if not s["answer"].get("ok"))
    starved = "".join(f"\n    starvation at tick {x['tick']}, {x['since_last_send_s']} s after "
                      f"the last send; replans then: {x['replans_around']}"
                      for x in r["starved"])
    return (f"{r['label']:<10} starvations {r['starvations']}  faults {r['faults']}  "
            f"planner failures {r['planner_failures']}  falls {r['falls']}  answered "
            f"{answered}/{len(r['sends'])} (accepted {ok}, slowest answer {ans:.2f} s)  "
            f"reaction max {worst:.2f} s: [{react}]  planner latency ms "
            f"{r['planner_latency_ms']}{errors}{starved}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-baseline", action="store_true")
    p.add_argument("--json", default=None, help="write the results here")
    p.add_argument("--out", default=None, help="keep the run directories here (default: a "
                   "new temporary directory, kept)")
    args = p.parse_args()
    from rbfm_sdk.runtime.runner import resolve_bundle

    table = resolve_bundle(None).text_encoder()
    known = [t for t in TEXTS if table.lookup(t) is not None]
    if known:
        print(f"bench_streaming: {known} are in the bundle's table: not novel", file=sys.stderr)
        return 2
    load = os.getloadavg()
    print(f"machine: {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} "
          f"{load[2]:.2f} at start", flush=True)
    results = []
    root = Path(args.out or tempfile.mkdtemp(prefix="bench_streaming_"))
    print(f"run directories under {root}", flush=True)
    for i in range(args.runs):
        r = one_run(f"novel-{i}", args.seed + i, None, root)
        print(_row(r), flush=True)
        results.append(r)
    if not args.no_baseline:
        from rbfm_sdk.text import MiniLMTextEncoder, encode_table

        enc = MiniLMTextEncoder()
        enc.serve_from_process(lowest_priority=False)
        pre = encode_table(enc, list(TEXTS))
        enc.close()
        r = one_run("table", args.seed, pre, root)
        print(_row(r), flush=True)
        results.append(r)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at the end")
    novel = [r for r in results if r["label"].startswith("novel")]
    reactions = [s["reaction_s"] for r in novel for s in r["sends"]]
    verdict = (all(r["starvations"] == 0 and r["faults"] == 0 for r in novel)
               and all(x is not None and x <= REACTION_MAX_S for x in reactions))
    print(f"must show (0 starvations, 0 faults, every send answered and reacted to within "
          f"{REACTION_MAX_S:g} s): {'yes' if verdict else 'NO'}")
    if args.json:
        for r in results:
            for s in r["sends"]:
                s.pop("sent_s", None)
        Path(args.json).write_text(json.dumps({"load_start": load, "results": results},
                                              indent=1))
    return 0 if verdict else 1


if __name__ == "__main__":
    sys.exit(main())
