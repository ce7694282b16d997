"""``rbfm-sdk train planner``: the paper's planner recipe on a corpus directory."""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

HELP = "train the motion planner (paper §3.1 recipe) on a corpus; resumable"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--corpus", required=True, nargs="+", metavar="DIR",
                   help="corpus directory (several: merged in this order)")
    p.add_argument("--out", required=True, metavar="DIR", help="run directory (checkpoints)")
    p.add_argument("--minutes", type=float, default=None,
                   help="stop after this much wall time (checkpointed; --resume continues)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument("--init-from", metavar="PLANNER.pt|BUNDLE", default=None,
                   help="fine-tune: start from this planner checkpoint's weights, or a "
                        "bundle's (its frozen TorchScript read back; same --size)")
    p.add_argument("--steps", type=int, default=5000, help="schedule length in steps")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--ckpt-every", type=int, default=250)
    p.add_argument("--size", choices=("demo", "paper", "tiny"), default="demo",
                   help="model size (tiny: 2 layers d 32, for smoke tests)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--teacher-frac", type=float, default=0.3,
                   help="fraction of the steps with teacher-forced prefixes only (0 to fine-tune)")
    p.add_argument("--start-stop-weight", type=float, default=4.0,
                   help="how much more often windows where a gait starts or stops are drawn")
    p.add_argument("--corpus-mix", type=float, nargs="+", default=(), metavar="SHARE",
                   help="share of the training draws per --corpus directory (normalised; "
                        "default: in proportion to their windows)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--text-encoder", choices=("minilm", "hash"), default="minilm",
                   help="minilm (the SDK's encoder) or hash (no semantics; smoke tests)")
    p.add_argument("--teacher-forcing-only", action="store_true",
                   help="ablation: no scheduled self-rollout prefixes")
    p.add_argument("--no-temporal-losses", action="store_true",
                   help="ablation: no velocity / acceleration losses")
    p.add_argument("--no-contact-loss", action="store_true",
                   help="ablation: no foot-contact loss")
    p.add_argument("--dense", action="store_true",
                   help="ablation: dense 71-dim representation instead of the compact 36")


def recipe_from_args(args: argparse.Namespace):  # noqa: ANN201
    from rbfm_sdk.training.planner_recipe import RecipeConfig

    r = RecipeConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                     ckpt_every=args.ckpt_every, seed=args.seed, teacher_frac=args.teacher_frac,
                     start_stop_weight=args.start_stop_weight,
                     corpus_mix=tuple(args.corpus_mix))
    if args.teacher_forcing_only:
        r = replace(r, rollout_chunks=1)
    if args.no_temporal_losses:
        r = replace(r, w_vel=0.0, w_acc=0.0)
    if args.no_contact_loss:
        r = replace(r, w_contact=0.0)
    if args.dense:
        r = replace(r, representation="dense")
    return r


def run(args: argparse.Namespace) -> int:
    import torch

    from rbfm_sdk.models.planner import PlannerConfig
    from rbfm_sdk.training.planner_recipe import (
        PlannerTrainer,
        default_encoder,
        describe,
        hash_encoder,
    )

    torch.set_num_threads(max(1, args.threads))
    out = Path(args.out)
    if (out / "train_state.pt").exists() and not args.resume:
        print(f"rbfm-sdk train planner: {out} holds a run; pass --resume or a new --out",
              file=sys.stderr)
        return 2
    recipe = recipe_from_args(args)
    cfg = (PlannerConfig(n_layers=2, d_model=32, n_heads=4, text_dim=384)
           if args.size == "tiny" else getattr(PlannerConfig, args.size)())
    if recipe.representation == "dense":
        from rbfm_sdk.training.dense import DENSE_DIM

        cfg = replace(cfg, frame_dim=DENSE_DIM)
    from rbfm_sdk.training.expert_corpus import corpus_follow_lead_s

    cfg = replace(cfg, target_lead_s=corpus_follow_lead_s(args.corpus))
    encoder = default_encoder() if args.text_encoder == "minilm" else hash_encoder()
    trainer = PlannerTrainer(args.corpus, out, recipe, cfg, encoder)
    if args.resume:
        trainer.resume()
    elif args.init_from:
        trainer.init_from(args.init_from)
        if trainer.renormalized:
            print(f"init-from: re-normalised dimensions {trainer.renormalized} (this corpus "
                  f"moves them outside the checkpoint's statistics)")
    info = describe(trainer)
    run_info = {"recipe": asdict(recipe), "model": cfg.to_dict(), "init_from": args.init_from,
                "renormalized": trainer.renormalized, **info}
    (out / "run.json").write_text(json.dumps(run_info, indent=1))
    print(f"planner: {info['params'] / 1e6:.2f} M params, {info['train_windows']} train "
          f"windows, {info['texts']} texts; step {trainer.step}/{recipe.steps}")
    bar = ProgressBar(recipe.steps)
    last = trainer.run(minutes=args.minutes, on_progress=bar.update)
    bar.close()
    state = "done" if last.step >= recipe.steps else "stopped (resume with --resume)"
    print(f"{state} at step {last.step} after {last.elapsed_s / 60:.1f} min; checkpoint "
          f"{out / 'planner.pt'}; curves {out / 'loss.csv'} and {out / 'loss.png'}")
    return 0


class ProgressBar:
    """One-line progress on a TTY, a line per checkpoint otherwise."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.tty = sys.stdout.isatty()
        self._last = 0.0

    def update(self, p) -> None:  # noqa: ANN001 - planner_recipe.Progress
        frac = p.step / max(1, self.total)
        eta = p.elapsed_s / max(p.step, 1) * (self.total - p.step) / 60.0
        val = f" val {p.val_loss:.4f}" if p.val_loss is not None else ""
        line = (f"[{'#' * int(30 * frac):<30}] {p.step}/{self.total} loss {p.loss:.4f} "
                f"p_gt {p.p_gt:.2f}{val} {p.elapsed_s / 60:.1f} min (eta {eta:.0f} min)")
        if self.tty and time.monotonic() - self._last > 0.5:
            print("\r" + line, end="", flush=True)
            self._last = time.monotonic()
        if p.checkpoint is not None:
            print(("\r" if self.tty else "") + line + " [checkpoint]", flush=True)

    def close(self) -> None:
        if self.tty:
            print()
