"""``rbfm-sdk bench``'s plots, written beside ``results.json``:

* ``success_falls.png`` — task success and fall rate per system, each with its 95 % Wilson
  interval as an error bar (the aggregates of :func:`~rbfm_sdk.bench.suite.aggregate`);
* ``survival.png`` — survival curves: the fraction of a system's episodes still up (no fault
  yet: a fall, a joint over its limit...; the supervisor damps on the first) against time,
  capped at 32 s as in the paper's survival metric (§4 "Evaluation & Metrics"), one line per
  system.

Drawn on matplotlib's Agg canvas directly (no ``pyplot``, so no global backend is chosen
and no display is needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk.bench.suite import SURVIVAL_CAP_S


def survival_curve(episodes: list[dict[str, Any]], duration_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Step points ``(t_s, fraction up)`` of one system's episodes: 1 at 0, a step down at
    each episode's first fault, flat to ``min(duration_s, 32 s)``."""
    end = min(duration_s, SURVIVAL_CAP_S)
    n = len(episodes)
    faults = sorted(min(float(e["t_fault_s"]), end) for e in episodes
                    if e.get("t_fault_s") is not None and e["t_fault_s"] < end)
    t = [0.0]
    up = [1.0]
    for i, tf in enumerate(faults):
        t.append(tf)
        up.append(1.0 - (i + 1) / n)
    t.append(end)
    up.append(up[-1])
    return np.asarray(t), np.asarray(up)


def write_plots(results: dict[str, Any], out: Path) -> list[Path]:
    """Write both plots of ``results`` (``rbfm-sdk bench``'s results.json) into ``out``;
    their paths."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    systems = results["systems"]
    names = list(systems)
    c = results["config"]
    note = (f"{c['episodes']} episodes of {c['duration_s']:g} s per system, seed {c['seed']}, "
            f"pushes {'on' if c['pushes'] else 'off'}")
    out.mkdir(parents=True, exist_ok=True)

    fig = Figure(figsize=(max(6.0, 1.1 * len(names) + 2.0), 4.2), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    x = np.arange(len(names))
    w = 0.38
    for j, (key, label, color) in enumerate((("success_rate", "success", "tab:green"),
                                             ("fall_rate", "falls", "tab:red"))):
        vals = np.array([systems[s]["aggregate"][key] for s in names], dtype=float)
        cis = [systems[s]["aggregate"].get(key + "_ci") for s in names]
        lo = np.array([v - ci[0] if ci else 0.0 for v, ci in zip(vals, cis, strict=True)])
        hi = np.array([ci[1] - v if ci else 0.0 for v, ci in zip(vals, cis, strict=True)])
        ax.bar(x + (j - 0.5) * w, 100 * vals, w, yerr=100 * np.vstack([lo, hi]),
               capsize=3, color=color, alpha=0.8, label=label)
    ax.set_xticks(x, names, rotation=30 if len(names) > 4 else 0, ha="right"
                  if len(names) > 4 else "center")
    ax.set_ylim(0, 115)
    ax.set_ylabel("% of episodes")
    ax.set_xlabel(note, fontsize=8)
    ax.set_title("success and falls per system (95 % Wilson intervals)")
    ax.legend(loc="upper right", ncol=2, fontsize=8)
    fig.tight_layout()
    bars = out / "success_falls.png"
    fig.savefig(bars)

    fig = Figure(figsize=(6.4, 4.2), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    end = min(float(c["duration_s"]), SURVIVAL_CAP_S)
    for i, s in enumerate(names):
        t, up = survival_curve(systems[s]["episodes"], float(c["duration_s"]))
        # a small vertical offset per line keeps overlapping curves (all 100 %) visible
        ax.step(t, 100 * up - 0.6 * i, where="post", label=s, lw=1.6)
    ax.set_xlim(0, end)
    ax.set_ylim(-2 - 0.6 * len(names), 103)
    ax.set_xlabel(f"time s ({note})", fontsize=8)
    ax.set_ylabel("% of episodes still up")
    ax.set_title(f"survival, capped at {SURVIVAL_CAP_S:g} s (lines 0.6 % apart to stay "
                 "visible)", fontsize=10)
    ax.legend(loc="lower left", fontsize=8, ncol=2)
    fig.tight_layout()
    surv = out / "survival.png"
    fig.savefig(surv)
    return [bars, surv]
