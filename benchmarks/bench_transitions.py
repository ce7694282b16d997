"""Transition matrix (issue 29 item 2): every ordered pair of a command set, switched at two
phases, lockstep, on the batched engine; does any switch fault, fall or push a joint
towards its limit?

The command set (default): the bench's held-out texts (``rbfm_sdk/bench/prompts.yaml``),
"walk forward", "turn left", "stand still" and a static target (x=1.5, y=0, z=1 m, sent with
the text "walk up to the marker and touch it"). Each episode starts with one command (or
none: the planner's unconditioned plan), switches to another at the phase (``--phases``,
default 6 and 6.5 s) and runs ``--after`` seconds more. Besides the commands, every source
switches to ``clear`` (text and target cleared) and ``stop`` (the run's controlled stop:
STOPPING, then damping, which is no fault), and ``none`` (no command yet) switches to every
command. A switch to a text clears the target; a switch to the target sends its text.

Per pair (worst over the phases): faults and falls (any, before or after the switch),
``vel`` the measured joints' largest speed after the switch as a share of their limit
(``dq_max``; the supervisor faults above 1), ``Δref`` the executed reference's largest step
of a joint between two ticks within 2 s of the switch (rad), and the planner's largest
seam jump there (its new chunk's first frame against the previous plan, rad; what the
ensemble has to absorb). Prints the matrix (``.`` no fault, ``F`` a fault, ``X`` a fall)
and a summary line; ``--json`` writes every episode.

    python benchmarks/bench_transitions.py               # full: 338 episodes
    python benchmarks/bench_transitions.py --quick       # the once-faulting switches
    python benchmarks/bench_transitions.py --no-transition   # the ensemble's seams unbounded

Episodes run in ``--workers`` processes (default: 2, or 1 on one CPU), each a
:class:`~rbfm_sdk.bench.engine.BatchedEngine` over its share.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

#: the target of the default set (robot world, m) and the text sent with it
TARGET_W = (1.5, 0.0, 1.0)
TARGET_TEXT = "walk up to the marker and touch it"
EXTRA_TEXTS = ("walk forward", "turn left", "stand still")
#: --quick: the switches that faulted on main before bounded seams (wave -> raise; raise ->
#: walk, turn, stand), one text -> target, target -> text, to stop, from none
QUICK = (("wave right hand", "raise both arms"), ("raise both arms", "walk forward"),
         ("raise both arms", "turn left"), ("raise both arms", "stand still"),
         ("wave right hand", "target"), ("target", "raise both arms"),
         ("raise both arms", "stop"), ("none", "raise both arms"))
REF_WINDOW_S = 2.0  # how long after a switch the reference's steps are read


@dataclass(frozen=True)
class Cmd:
    """One command of the set: ``kind`` text | target | none (no command: start only) |
    clear (text and target cleared: switch only) | stop (switch only)."""

    name: str
    kind: str
    text: str | None = None
    target_w: tuple[float, float, float] | None = None


def command_set(quick: bool = False) -> list[Cmd]:
    """The default set (module docstring); ``quick``: the commands :data:`QUICK` names."""
    from rbfm_sdk.bench.suite import load_prompts

    texts = [p.text for p in load_prompts() if p.kind == "text" and p.text]
    if quick:
        texts = ["wave right hand", "raise both arms", "walk forward", "turn left",
                 "stand still"]
    cmds = [Cmd(t, "text", text=t) for t in dict.fromkeys([*texts, *EXTRA_TEXTS])]
    return [*cmds, Cmd("target", "target", text=TARGET_TEXT, target_w=TARGET_W)]


def pairs(cmds: list[Cmd], quick: bool = False) -> list[tuple[Cmd, Cmd]]:
    """Every ordered (from, to) pair: the commands and ``none`` as sources; the other
    commands, ``clear`` and ``stop`` as destinations (``quick``: :data:`QUICK`)."""
    none, clear, stop = Cmd("none", "none"), Cmd("clear", "clear"), Cmd("stop", "stop")
    by_name = {c.name: c for c in [*cmds, none, clear, stop]}
    if quick:
        return [(by_name[a], by_name[b]) for a, b in QUICK]
    return [(a, b) for a in [*cmds, none] for b in [*cmds, clear, stop]
            if a.name != b.name and not (a.kind == "none" and b.kind == "clear")]


def switch_command(dst: Cmd) -> Any:
    """The :class:`~rbfm_sdk.runtime.commands.Command` that switches to ``dst``."""
    from rbfm_sdk.runtime.commands import Command

    if dst.kind == "stop":
        return Command(stop=True, source="bench")
    if dst.kind == "clear":
        return Command(clear=("text", "target"), source="bench")
    if dst.kind == "target":
        return Command(text=dst.text, target_w=dst.target_w, source="bench")
    return Command(text=dst.text, clear=("target",), source="bench")


def run_config(src: Cmd, phase_s: float, after_s: float, seed: int, bounded: bool) -> Any:
    from rbfm_sdk.runtime.chunks import EnsembleConfig
    from rbfm_sdk.runtime.replan import ReplanConfig
    from rbfm_sdk.runtime.runner import RunConfig

    ensemble = EnsembleConfig() if bounded else EnsembleConfig(transition=None)
    return RunConfig(hal="mujoco", lockstep=True, duration_s=phase_s + after_s,
                     text=src.text, target_w=src.target_w, replan=ReplanConfig(seed=seed),
                     ensemble=ensemble)


def _engine_class() -> Any:
    from rbfm_sdk.bench.engine import BatchedEngine

    class SwitchingEngine(BatchedEngine):
        """The batched engine with each episode's switch queued on its command state
        before the first tick (``CommandState.inject``: applied by the poll of its tick,
        as a live command)."""

        switches: list[tuple[int, Any]] = []

        def _step_all(self, runtimes: Any, *args: Any, **kwargs: Any) -> None:
            for rt, (tick, cmd) in zip(runtimes, self.switches, strict=True):
                rt.loop.commands.inject(tick, cmd)
            super()._step_all(runtimes, *args, **kwargs)

    return SwitchingEngine


def episode_metrics(arrays: dict[str, np.ndarray], events: list[dict], seams: list,
                    switch_tick: int, dq_max: np.ndarray, dt_s: float) -> dict[str, Any]:
    """Faults, falls, the measured joints' speed after the switch against ``dq_max``, the
    reference's largest step and the planner's largest seam jump near the switch."""
    from rbfm_sdk.motion import JOINTS
    from rbfm_sdk.runtime.safety import Mode

    faults = [e for e in events if e.get("kind") == "fault"]
    ticks = arrays["tick"]
    q = arrays["measured"][:, JOINTS]
    # up to damping (a stop's, or a fault's: the damped robot's collapse is no switch's)
    after = (ticks[1:] >= switch_tick) & (arrays["mode"][1:] != int(Mode.DAMPING))
    if faults:  # up to the first fault: the damped robot's fall is not the switch's speed
        after &= ticks[1:] <= faults[0]["tick"]
    speed = np.abs(np.diff(q, axis=0)) / dt_s / dq_max
    ref = arrays["reference"][:, JOINTS]
    near = (ticks[1:] >= switch_tick) & (ticks[1:] < switch_tick + REF_WINDOW_S / dt_s)
    steps = np.abs(np.diff(ref, axis=0))
    ok = near & np.all(np.isfinite(steps), axis=1)
    seam_jump = [float(np.max(np.abs(new[JOINTS] - old[JOINTS]))) for k, new, old in seams
                 if switch_tick <= k < switch_tick + REF_WINDOW_S / dt_s]
    return {"faults": [f"{e.get('fault')}@{(e['tick'] - ticks[0]) * dt_s:.2f}s"
                       for e in faults],
            "fell": any(e.get("fault") == "fall" for e in faults),
            "vel_ratio": float(speed[after].max()) if after.any() else 0.0,
            "ref_step_rad": float(steps[ok].max()) if ok.any() else 0.0,
            "seam_jump_rad": max(seam_jump, default=0.0)}


def run_share(share: list[dict[str, Any]], bounded: bool) -> list[dict[str, Any]]:
    """Run one worker's episodes on a batched engine; their metrics, in order."""
    from rbfm_sdk.config import load_robot_config

    robot = load_robot_config()
    engine = _engine_class()(robot=robot)
    dt = robot.control_dt_s
    configs, engine.switches = [], []
    for ep in share:
        configs.append(run_config(Cmd(**ep["src"]), ep["phase_s"], ep["after_s"], ep["seed"],
                                  bounded))
        engine.switches.append((round(ep["phase_s"] / dt), switch_command(Cmd(**ep["dst"]))))
    out = []
    for ep, res in zip(share, engine.run(configs), strict=True):
        m = episode_metrics(res.recorder.arrays(), res.recorder.events, res.seams,
                            round(ep["phase_s"] / dt), robot.dq_max, dt)
        out.append({"from": ep["src"]["name"], "to": ep["dst"]["name"],
                    "phase_s": ep["phase_s"], **m})
    return out


def run_matrix(quick: bool, phases: list[float], after_s: float, seed: int, bounded: bool,
               workers: int) -> list[dict[str, Any]]:
    eps = [{"src": vars(a), "dst": vars(b), "phase_s": p, "after_s": after_s, "seed": seed}
           for a, b in pairs(command_set(quick), quick) for p in phases]
    if workers <= 1:
        return run_share(eps, bounded)
    import multiprocessing

    shares = [eps[i::workers] for i in range(workers)]
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        done = list(pool.map(run_share, shares, [bounded] * workers))
    results: list[dict[str, Any]] = [{}] * len(eps)
    for i, part in enumerate(done):
        results[i::workers] = part
    return results


def worst_per_pair(results: list[dict[str, Any]]) -> dict[tuple[str, str], dict[str, Any]]:
    cells: dict[tuple[str, str], dict[str, Any]] = {}
    for r in results:
        c = cells.setdefault((r["from"], r["to"]), {"faults": 0, "falls": 0, "vel_ratio": 0.0,
                                                    "ref_step_rad": 0.0, "seam_jump_rad": 0.0})
        c["faults"] += bool(r["faults"])
        c["falls"] += r["fell"]
        for k in ("vel_ratio", "ref_step_rad", "seam_jump_rad"):
            c[k] = max(c[k], r[k])
    return cells


def print_matrix(cells: dict[tuple[str, str], dict[str, Any]]) -> None:
    rows = list(dict.fromkeys(a for a, _ in cells))
    to = list(dict.fromkeys(b for _, b in cells))
    last = [b for b in ("clear", "stop") if b in to]
    cols = [r for r in rows if r in to] + [b for b in to if b not in rows and b not in last]
    cols += last
    w = max(len(r) for r in rows)
    print("matrix (rows: from, columns: to; . ok, F fault, X fall; vel / Δref rad / seam rad):")
    for j, c in enumerate(cols):
        print(f"  [{j:2d}] {c}")
    print(" " * (w + 2) + "".join(f"{j:>3d}" for j in range(len(cols))))
    for r in rows:
        marks = []
        for c in cols:
            cell = cells.get((r, c))
            marks.append("  -" if cell is None else "  X" if cell["falls"]
                         else "  F" if cell["faults"] else "  .")
        print(f"{r:>{w}}  " + "".join(marks))
    print("pairs over 0.5 of a joint's speed limit, or with a fault:")
    for (a, b), c in cells.items():
        if c["faults"] or c["vel_ratio"] > 0.5:
            print(f"  {a} -> {b}: faults {c['faults']} falls {c['falls']} vel "
                  f"{c['vel_ratio']:.2f} Δref {c['ref_step_rad']:.3f} seam "
                  f"{c['seam_jump_rad']:.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the once-faulting switches only")
    ap.add_argument("--phases", default="6,6.5", help="switch times, s (default 6,6.5)")
    ap.add_argument("--after", type=float, default=4.0, help="seconds run after the switch")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--no-transition", action="store_true",
                    help="ablation: EnsembleConfig(transition=None), seams unbounded")
    ap.add_argument("--json", help="write every episode's metrics here")
    a = ap.parse_args(argv)
    try:
        phases = [float(p) for p in a.phases.split(",") if p.strip()]
    except ValueError:
        ap.error(f"--phases {a.phases!r}: expected seconds separated by commas, e.g. 6,6.5")
    if not phases or any(not 1.0 <= p <= 60.0 for p in phases):
        ap.error(f"--phases {a.phases!r}: each switch time must be in [1, 60] s")
    if not 0.5 <= a.after <= 60.0:
        ap.error(f"--after {a.after}: must be in [0.5, 60] s")
    if not 1 <= a.workers <= 64:
        ap.error(f"--workers {a.workers}: must be in [1, 64]")
    t0 = time.perf_counter()
    results = run_matrix(a.quick, phases, a.after, a.seed, not a.no_transition, a.workers)
    wall = time.perf_counter() - t0
    cells = worst_per_pair(results)
    print_matrix(cells)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"argv": sys.argv[1:], "wall_s": wall, "episodes": results}, f, indent=1)
    worst = max(results, key=lambda r: r["vel_ratio"])
    step = max(results, key=lambda r: r["ref_step_rad"])
    seam = max(results, key=lambda r: r["seam_jump_rad"])
    print(f"transitions{' (no-transition)' if a.no_transition else ''}: {len(results)} "
          f"episodes ({len(cells)} pairs x {len(phases)} phases): "
          f"faults {sum(bool(r['faults']) for r in results)}, "
          f"falls {sum(r['fell'] for r in results)}; max joint speed "
          f"{worst['vel_ratio']:.2f} of its limit ({worst['from']} -> {worst['to']}); max "
          f"reference step {step['ref_step_rad']:.3f} rad ({step['from']} -> {step['to']}); "
          f"max planner seam jump {seam['seam_jump_rad']:.2f} rad ({seam['from']} -> "
          f"{seam['to']}); {wall:.0f} s on {a.workers} worker(s)")
    return 1 if any(r["faults"] for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
