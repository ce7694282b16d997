"""The ONNX planner's guidance branches: only those a command needs, against a fixed three,
in the same invocation (issue 14, "planner chunk inside the running loop").

    python benchmarks/bench_planner_branches.py [--bundle DIR] [--calls 20] [--rounds 3]

Classifier-free guidance runs one denoiser branch per condition present plus the
unconditioned one, batched (:func:`rbfm_sdk.exporters.onnx.guidance_branches`). Before
format onnx-opset18-2 the exported graph always ran three; the baseline here feeds the same
graph those three (the missing conditions' branches with weight 0), so both rows run on the
same model file and must give the same chunk (the last column: their largest difference).
One intra-op thread, as the runtime's planner worker; rounds alternate the two.

Timings depend on what else runs on the machine: compare the rows of one invocation.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rbfm_sdk.exporters.onnx import guidance_branches  # noqa: E402
from rbfm_sdk.models.noise import seeded_normal_np  # noqa: E402

W_TEXT, W_TARGET = 2.5, 1.5


def three_branches(has_text: bool, has_target: bool) -> tuple[np.ndarray, ...]:
    """The old fixed batch ``[∅, text?, text? + target?]``, weights of absent terms 0."""
    wt, wg = W_TEXT * has_text, W_TARGET * has_target
    rows = ([0, int(has_text), int(has_text)], [0, 0, int(has_target)],
            [1.0 - wt, wt - wg, wg])
    return tuple(np.asarray(r, dtype=np.float32) for r in rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default=None, help="default: the shipped demo bundle")
    ap.add_argument("--calls", type=int, default=20, help="calls per round and row")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    import onnxruntime as ort

    from rbfm_sdk.runtime.runner import DEMO_BUNDLE

    path = Path(args.bundle or DEMO_BUNDLE) / "planner.onnx"
    options = ort.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = 1, 1
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    feed = {"prefix": rng.normal(size=(20, 36)).astype(np.float32),
            "text": rng.normal(size=384).astype(np.float32),
            "target": np.array([1.0, 0.5, 0.9], dtype=np.float32),
            "noise": seeded_normal_np(40 * 36, 3).reshape(40, 36)}

    def call(masks: tuple[np.ndarray, ...]) -> np.ndarray:
        names = ("text_mask", "target_mask", "mix")
        return session.run(None, {**feed, **dict(zip(names, masks, strict=True))})[0]

    print(f"{path}: one intra-op thread, {args.rounds} rounds x {args.calls} calls a row "
          "(ms)")
    print(f"{'command':<16} {'branches':>8} {'p50':>7} {'p99':>7}   {'3 branches':>10} "
          f"{'p50':>7} {'p99':>7}   {'saved p50':>9}  max|diff|")
    for has_text, has_target in ((True, False), (False, True), (True, True), (False, False)):
        rows = {"needed": guidance_branches(has_text, has_target, W_TEXT, W_TARGET),
                "three": three_branches(has_text, has_target)}
        diff = float(np.abs(call(rows["needed"]) - call(rows["three"])).max())
        times: dict[str, list[float]] = {k: [] for k in rows}
        for _ in range(args.rounds):
            for name, masks in rows.items():
                for _ in range(args.calls):
                    t0 = time.perf_counter()
                    call(masks)
                    times[name].append(1e3 * (time.perf_counter() - t0))
        q = {k: np.percentile(v, [50, 99]) for k, v in times.items()}
        label = {(True, False): "text", (False, True): "target", (True, True): "text+target",
                 (False, False): "none"}[(has_text, has_target)]
        saved = 1.0 - q["needed"][0] / q["three"][0]
        print(f"{label:<16} {len(rows['needed'][2]):>8} {q['needed'][0]:7.1f} "
              f"{q['needed'][1]:7.1f}   {3:>10} {q['three'][0]:7.1f} {q['three'][1]:7.1f}   "
              f"{saved:9.0%}  {diff:.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
