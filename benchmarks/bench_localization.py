"""Localisation benchmark: raw stream vs PoseFilter against ground truth, and a 1 s dropout.

The emulated trackers (pelvis walking a circle with step bob/sway, hand target on a scripted
path) stream through the impairments of ``firmware_configs/g1_29dof_localization.yaml``
(noise, latency, jitter, outliers) plus a scheduled dropout of both trackers. At every 50 Hz
control tick the same samples feed, in the same run:

* **raw** — the newest received sample, held (what a loop without a filter would use),
  moved into the robot world by the same calibration;
* **filtered** — ``Localization`` predicted to the tick (hold after 0.1 s, the shipped config);
* **filtered, 1 s extrapolation** — the same with ``max_extrapolation_s = 1.0``.

Reported: position RMS / p95 error and lag (the time shift that best aligns the estimate
with the truth) per tracker, pelvis orientation RMS, and in the dropout: max error, when the
stale flag rises and clears, and how long the estimate takes to come back within 2 cm.

    python benchmarks/bench_localization.py                  # real TCP on 127.0.0.1, real time
    python benchmarks/bench_localization.py --mode lockstep  # in-process, simulated time
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.localization.client import ClientConfig, TcpPoseClient
from rbfm_sdk.localization.config import LocalizationConfig, load_localization_config
from rbfm_sdk.localization.emulator import (
    Dropout,
    Impairments,
    ScriptedPelvis,
    ScriptedScene,
    TrackerRig,
)
from rbfm_sdk.localization.servers import EmulatorServer, ServerConfig
from rbfm_sdk.localization.service import (
    BufferedSource,
    EmulatedSource,
    Localization,
    SampleSource,
)
from rbfm_sdk.localization.so3 import Transform, quat_angle
from rbfm_sdk.localization.targets import parse_target_spec

DT_S = 0.02
TAUS_S = np.arange(-0.040, 0.1205, 0.001)


def _variant(cfg: LocalizationConfig, feed: BufferedSource, **changes: float) -> Localization:
    trackers = tuple(dataclasses.replace(t, filter=dataclasses.replace(t.filter, **changes))  # type: ignore[arg-type]
                     for t in cfg.trackers)
    return Localization(dataclasses.replace(cfg, trackers=trackers), feed)


@dataclasses.dataclass
class Run:
    log: dict[str, np.ndarray]
    scene: ScriptedScene
    t0_s: float
    calib: Transform  # estimated robot world seen from the true one (identity if perfect)


# (variant, tracker) → log key; variants share one sample stream
ESTIMATES = {("filtered", 0): "f_p", ("filtered", 1): "f_h", ("extrap_1s", 0): "x_p",
             ("extrap_1s", 1): "x_h", ("no_blend", 0): "n_p", ("no_blend", 1): "n_h"}


def _open_source(args: argparse.Namespace, scene: ScriptedScene, names: list[str],
                 imp: Impairments) -> tuple[float, SampleSource, EmulatorServer | None]:
    if args.mode == "lockstep":
        return 0.0, EmulatedSource(scene, names, imp), None
    server = EmulatorServer(ServerConfig(port=0), scene, names, imp,
                            duration_s=args.duration + 2.0)
    server.start()
    client = TcpPoseClient(ClientConfig(port=server.port)).start()
    if not server.wait_for_client(5.0):
        raise SystemExit("client did not connect")
    while server.t0_s is None:
        time.sleep(0.001)
    return server.t0_s, client, server


def run(args: argparse.Namespace) -> Run:
    cfg = load_localization_config()
    assert cfg.target is not None
    imp = dataclasses.replace(cfg.emulator, seed=args.seed,
                              latency_s=args.latency, jitter_s=args.jitter,
                              dropouts=(Dropout(start_s=args.dropout_at, duration_s=1.0),))
    rig = TrackerRig(Transform.of([2.0, -1.0, 0.0], math3d.from_yaw(np.array(0.6))),
                     cfg.root.mount)
    scene = ScriptedScene(rig, ScriptedPelvis(), parse_target_spec(args.target))
    names = [cfg.root.name, cfg.target.name]
    feeds = {name: BufferedSource() for name in ("filtered", "extrap_1s", "no_blend")}
    variants = {"filtered": _variant(cfg, feeds["filtered"]),
                "extrap_1s": _variant(cfg, feeds["extrap_1s"], max_extrapolation_s=1.0),
                "no_blend": _variant(cfg, feeds["no_blend"], recovery_blend_s=0.0)}
    main = variants["filtered"]
    log: dict[str, list] = {k: [] for k in ("t", "truth_p", "truth_q", "truth_h", "raw_p",
                                           "raw_q", "raw_h", "f_q", "f_ps", "f_hs",
                                           *ESTIMATES.values())}
    cost: dict[str, list[float]] = {"raw": [], "filtered": []}
    raw: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    t0, source, server = _open_source(args, scene, names, imp)
    t = t0
    try:
        for k in range(int(args.duration / DT_S)):
            t = t0 + k * DT_S
            if server is not None:
                time.sleep(max(t - time.monotonic(), 0.0))
            items = source.drain(t)
            for feed in feeds.values():
                feed.push(items)
            for r in items:
                if r.sample.valid:
                    raw[r.sample.tracker] = (np.array(r.sample.pos_m), np.array(r.sample.quat_wxyz))
            c0 = time.perf_counter()
            root_est, hand_est = main.estimate(names[0], t), main.estimate(names[1], t)
            cost["filtered"].append(time.perf_counter() - c0)
            ests = {key: variants[v].estimate(names[i], t) for (v, i), key in ESTIMATES.items()}
            if root_est is None or hand_est is None or any(e is None for e in ests.values()):
                continue
            c0 = time.perf_counter()
            rp, rq = main.calibration.pelvis_in_robot_world(*raw[names[0]])
            rh, _ = main.calibration.tracker_in_robot_world(*raw[names[1]], cfg.target.mount)
            cost["raw"].append(time.perf_counter() - c0)
            pelvis, hand = scene.truth(t)
            assert pelvis is not None and hand is not None
            row = {"t": t - t0, "truth_p": pelvis[0], "truth_q": pelvis[1], "truth_h": hand,
                   "raw_p": rp, "raw_q": rq, "raw_h": rh, "f_q": root_est.quat_wxyz,
                   "f_ps": root_est.stale, "f_hs": hand_est.stale,
                   **{key: e.pos_m for key, e in ests.items() if e is not None}}
            for key, val in row.items():
                log[key].append(val)
    finally:
        source.close()
        if server is not None:
            server.close()
    out = {k: np.array(v) for k, v in log.items()}
    out["gated"] = np.array(main.status(t).gated)
    for key, values in cost.items():
        out["cost_" + key] = np.array(values)
    calib = main.calibration.T_rw_tw @ rig.T_tw_rw
    for key in ("truth_p", "truth_h"):
        out[key + "_cal"] = calib.apply(out[key])
    out["truth_q_cal"] = math3d.mul(calib.quat_wxyz, out["truth_q"])
    return Run(log=out, scene=scene, t0_s=t0, calib=calib)


def _rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


def _lag_s(t: np.ndarray, est: np.ndarray, truth_at: Callable[[float], np.ndarray]) -> float:
    costs = [np.mean(np.sum((est - np.array([truth_at(ti - tau) for ti in t])) ** 2, axis=1))
             for tau in TAUS_S]
    return float(TAUS_S[int(np.argmin(costs))])


def report(run_: Run, args: argparse.Namespace) -> None:
    log, scene, t0, calib = run_.log, run_.scene, run_.t0_s, run_.calib
    t = log["t"]
    d0, d1 = args.dropout_at, args.dropout_at + 1.0
    steady = (t >= 2.0) & ~((t >= d0) & (t < d1 + 0.5))
    def pel(tr: float) -> np.ndarray:
        pose = scene.truth(t0 + tr)[0]
        assert pose is not None
        return calib.apply(pose[0])

    def hnd(tr: float) -> np.ndarray:
        target = scene.truth(t0 + tr)[1]
        assert target is not None
        return calib.apply(target)

    print(f"mode {args.mode}, {t[-1] - t[0]:.1f} s of 50 Hz ticks, latency {args.latency * 1e3:.0f}"
          f" ms + jitter {args.jitter * 1e3:.0f} ms, target {args.target}, seed {args.seed}, "
          f"outliers gated {int(log['gated'])}")
    print(f"world calibration error: {np.linalg.norm(calib.pos_m) * 1e3:.2f} mm, "
          f"{np.degrees(quat_angle(calib.quat_wxyz, np.array([1.0, 0, 0, 0]))):.3f} deg")
    print(f"{'steady state':24s} {'RMS mm':>8s} {'p95 mm':>8s} {'lag ms':>7s} "
          f"{'RMS incl. calib':>16s}")
    for name, truth_key, fn, pairs in (
        ("pelvis", "truth_p", pel, (("raw", "raw_p"), ("filtered", "f_p"))),
        ("hand", "truth_h", hnd, (("raw", "raw_h"), ("filtered", "f_h"))),
    ):
        for label, key in pairs:
            err = np.linalg.norm(log[key] - log[truth_key + "_cal"], axis=1)[steady]
            total = np.linalg.norm(log[key] - log[truth_key], axis=1)[steady]
            lag = _lag_s(t[steady][::2], log[key][steady][::2], fn)
            print(f"  {name + ' ' + label:22s} {_rms(err) * 1e3:8.2f} "
                  f"{np.percentile(err, 95) * 1e3:8.2f} {lag * 1e3:7.0f} {_rms(total) * 1e3:16.2f}")
    for label, key in (("raw", "raw_q"), ("filtered", "f_q")):
        ang = np.array([quat_angle(a, b)
                        for a, b in zip(log[key], log["truth_q_cal"], strict=True)])
        print(f"  pelvis orientation {label:8s} RMS {np.degrees(_rms(ang[steady])):.3f} deg")
    print("cost per 50 Hz tick (both trackers, ~4 samples): raw hold + transform "
          f"{np.median(log['cost_raw']) * 1e3:.3f} ms median, filtered facade "
          f"{np.median(log['cost_filtered']) * 1e3:.3f} ms median / "
          f"{np.percentile(log['cost_filtered'], 99) * 1e3:.3f} ms p99")
    print(f"1 s dropout of both trackers at t = {d0:.1f} s")
    win = (t >= d0) & (t < d1 + 0.5)
    for name, truth_key, keys, stale_key in (
        ("pelvis", "truth_p", ("raw_p", "f_p", "x_p", "n_p"), "f_ps"),
        ("hand", "truth_h", ("raw_h", "f_h", "x_h", "n_h"), "f_hs"),
    ):
        errs = [np.linalg.norm(log[k] - log[truth_key], axis=1) for k in keys]
        stale = log[stale_key].astype(bool)
        rise = t[win & stale][0] - d0 if np.any(win & stale) else float("nan")
        after = (t >= d1) & ~stale
        clear = t[after][0] - d1 if np.any(after) else float("nan")
        back = (t >= d1) & (errs[1] < 0.02)
        rec = t[back][0] - d1 if np.any(back) else float("nan")
        print(f"  {name:6s} max error raw {errs[0][win].max() * 1e3:6.1f} mm, filtered (hold "
              f"after 0.1 s) {errs[1][win].max() * 1e3:6.1f} mm, extrapolating 1 s "
              f"{errs[2][win].max() * 1e3:6.1f} mm")
        steps = [np.linalg.norm(np.diff(log[k], axis=0), axis=1)[win[1:]].max()
                 for k in (keys[1], keys[3], truth_key)]
        print(f"         stale rises {rise * 1e3:.0f} ms after the dropout starts, clears "
              f"{clear * 1e3:.0f} ms after it ends; within 2 cm again after {rec * 1e3:.0f} ms")
        print(f"         largest output step per tick on recovery: {steps[0] * 1e3:.1f} mm with "
              f"the 0.3 s blend, {steps[1] * 1e3:.1f} mm without (truth {steps[2] * 1e3:.1f} mm)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--mode", choices=("tcp", "lockstep"), default="tcp")
    parser.add_argument("--duration", type=float, default=25.0)
    parser.add_argument("--dropout-at", type=float, default=12.0)
    parser.add_argument("--target", default="circle:radius=1,period=20")
    parser.add_argument("--latency", type=float, default=0.010)
    parser.add_argument("--jitter", type=float, default=0.002)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    report(run(args), args)


if __name__ == "__main__":
    main()
