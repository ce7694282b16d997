"""``rbfm-sdk eval``: evaluate trained models on a corpus.

``eval planner`` reports the paper's text-to-motion metrics (R@k, FID, MM-Dist) measured by
a retrieval evaluator trained on the same corpus (trained and saved on first use), plus foot
skating, jerk, chunk-boundary continuity, target error and 30 s rollout stability. Other
subjects can be added to :data:`SUBJECTS` like ``train``'s recipes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "evaluate a trained planner on a corpus (R@3, FID, MM-Dist, skating, jerk, rollouts)"
SUBJECTS = ("planner",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="subject", required=True, metavar="WHAT")
    p = sub.add_parser("planner", help=HELP, description=HELP)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", metavar="CKPT", help="planner checkpoint (.pt)")
    src.add_argument("--bundle", metavar="DIR", help="exported bundle (TorchScript planner)")
    p.add_argument("--corpus", required=True, nargs="+", metavar="DIR",
                   help="corpus directory (several: merged in this order)")
    p.add_argument("--evaluator", metavar="PT",
                   help="retrieval evaluator (default: <first corpus>/evaluator.pt; trained "
                        "if absent)")
    p.add_argument("--evaluator-steps", type=int, default=1500)
    p.add_argument("--windows", type=int, default=192, help="test windows to generate")
    p.add_argument("--rollouts", type=int, default=8, help="perturbed-prefix rollouts")
    p.add_argument("--seconds", type=float, default=30.0, help="rollout length")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--text-encoder", choices=("minilm", "hash"), default="minilm")
    p.add_argument("--out", metavar="JSON", help="write the metrics here")
    p.add_argument("--render", metavar="PNG",
                   help="also render planner rollouts of a few test commands as a contact sheet")
    p.add_argument("--render-seconds", type=float, default=8.0)
    p.add_argument("--robot", default="g1_29dof")


def run(args: argparse.Namespace) -> int:
    import torch

    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.training import evaluation as V
    from rbfm_sdk.training import evaluator as E
    from rbfm_sdk.training.corpus import load_corpus
    from rbfm_sdk.training.planner_recipe import default_encoder, hash_encoder
    from rbfm_sdk.training.recipe_io import TextBank
    from rbfm_sdk.training.windows import WindowSampler

    torch.set_num_threads(1)
    robot = load_robot_config(args.robot)
    corpus = load_corpus(args.corpus)
    encoder = default_encoder() if args.text_encoder == "minilm" else hash_encoder()
    # caches live in the first corpus directory; a merge gets its own (named by its parts)
    home = Path(args.corpus[0])
    tag = "" if len(args.corpus) == 1 else "_" + corpus.name.replace("+", "_")
    cache = home / f"text_embeddings_{args.text_encoder}{tag}.npz"
    bank = TextBank.for_corpus(corpus, encoder, cache)
    ev_path = Path(args.evaluator) if args.evaluator else home / f"evaluator{tag}.pt"
    if ev_path.exists():
        ev = E.load_evaluator(ev_path)
    else:
        print(f"training the retrieval evaluator ({args.evaluator_steps} steps) -> {ev_path}")
        sampler = WindowSampler(corpus, "train")
        ev = E.train_evaluator(sampler, bank.lookup, bank.dim, steps=args.evaluator_steps,
                               seed=args.seed, log=lambda s, v: print(f"  step {s} loss {v:.3f}"))
        E.save_evaluator(ev, ev_path)
    planner = _planner(args, robot)
    cfg = V.EvalConfig(n_windows=args.windows, n_rollouts=args.rollouts,
                       rollout_s=args.seconds, seed=args.seed)
    result = V.evaluate_planner(planner, corpus, ev, bank.lookup, robot, cfg)
    result["planner_source"] = args.checkpoint or args.bundle
    print(format_table(result))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))
        print(f"wrote {args.out}")
    if args.render:
        png = V.render_rollouts(planner, corpus, bank.lookup, robot, args.render,
                                seconds=args.render_seconds, seed=args.seed)
        print(f"wrote {png}")
    return 0


def _planner(args: argparse.Namespace, robot):  # noqa: ANN001, ANN202
    if args.bundle:
        from rbfm_sdk.bundle import load_bundle

        planner, _, _ = load_bundle(args.bundle, robot, warmup=False)
        return planner
    from rbfm_sdk.models.adapters import ModelPlanner, torch_sample_fn
    from rbfm_sdk.models.checkpoint import load_planner_checkpoint

    cfg, sampler = load_planner_checkpoint(args.checkpoint)
    if cfg.frame_dim != 36:
        from rbfm_sdk.training.dense import DENSE_DIM, DensePlanner

        if cfg.frame_dim == DENSE_DIM:
            return DensePlanner(sampler, cfg)
    return ModelPlanner(torch_sample_fn(sampler), prefix_len=cfg.prefix_len,
                        chunk_len=cfg.chunk_len, text_dim=cfg.text_dim,
                        guidance_text=cfg.guidance_text, guidance_target=cfg.guidance_target)


METRICS = ("R@1", "R@3", "FID", "MM-Dist", "foot_skating", "penetration_m", "jerk_rad_s3",
           "boundary_jump_rad", "boundary_jump_over_step", "target_error_m", "survival",
           "mean_time_to_failure_s", "rollout_foot_skating", "rollout_jerk_rad_s3")


def format_table(result: dict) -> str:
    rows = result["rows"]
    lines = [f"{'metric':<26}" + "".join(f"{name:>14}" for name in rows)]
    for m in METRICS:
        cells = []
        for name in rows:
            v = rows[name].get(m)
            cells.append(f"{'-':>14}" if v is None else f"{v:>14.4g}")
        lines.append(f"{m:<26}" + "".join(cells))
    return "\n".join(lines)
