"""The planner training recipe of the paper (§3.1), on a :mod:`.corpus` directory.

* **x0-prediction MSE** ``L_diff`` in normalised units (§3.1 eq. ``L_diff``).
* **Temporal losses** (§3.1 "Replanning Smoothness"): MSE of the first and second
  differences of the predicted chunk, *including the prefix-to-chunk boundary* (zero-order
  continuity), against the ground truth's, in the same normalised units as ``L_diff``.
* **Scheduled auto-regressive prefix sampling** (§3.1): teacher forcing for the first
  ``teacher_frac`` of the steps, then the probability of a ground-truth prefix decays
  linearly to ``p_gt_min``; the other samples get a **self-rollout** prefix: the model
  generates ``k ∈ [1, rollout_chunks − 1]`` chunks from the ground-truth start with a few
  DDIM steps (no gradient), each re-canonicalised to its newest frame (ego-centric reset),
  and chunk ``k`` is supervised with the ground truth.
* **Foot-contact loss** (the foot-contact term of MDM's geometric losses, Tevet et al. 2023;
  not in the ReactiveBFM paper): where the ground truth has a foot on the floor (lowest sole
  < ``CONTACT_M``, sliding < ``STILL_M_PER_FRAME``) the predicted soles
  (:class:`.torch_fk.FootKinematics`) must not move, squared velocity in (m/s)², from the
  prefix's last frame on. The x0 MSE alone left the demo planner's feet sliding on 37 %
  (text guidance 1) to 59 % (2.5) of the frames of test-split windows where a walk starts
  from a standstill; fine-tuned with this loss, 6.5 % / 9.8 %.
* **Gaussian prefix noise** (domain randomisation), **independent text / target dropout**,
  **simulated cross-motion transitions** (:class:`.windows.WindowSampler`).

Training state (weights, optimiser, RNGs, step, schedule) is checkpointed every
``ckpt_every`` steps; resuming reproduces an uninterrupted run exactly.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from rbfm_sdk.config import load_robot_config
from rbfm_sdk.models.checkpoint import save_checkpoint
from rbfm_sdk.models.diffusion import ddim_timesteps
from rbfm_sdk.models.planner import PlannerConfig, PlannerNet
from rbfm_sdk.motion import FPS
from rbfm_sdk.training import dense
from rbfm_sdk.training import torch_frames as tf
from rbfm_sdk.training.corpus import load_corpus
from rbfm_sdk.training.recipe_io import LossLog, TextBank, load_state, save_state
from rbfm_sdk.training.torch_fk import FootKinematics
from rbfm_sdk.training.windows import WindowBatch, WindowSampler

Encoder = Callable[[list[str]], np.ndarray]
# Recipe fields added after runs were first saved, with the value that reproduces those runs:
# resuming one continues its own recipe (a run saved before the contact loss existed resumes
# only with ``w_contact = 0``, ``--no-contact-loss``), never a silently changed one.
ADDED_RECIPE_FIELDS = {"representation": "compact", "start_stop_weight": 1.0, "w_contact": 0.0,
                       "corpus_mix": ()}
MIN_STD = 1e-2  # the floor of a dimension's normalisation std (a joint the data never moves)
RENORM_Z = 4.0  # init_from: a dimension this many stds off the checkpoint's is re-normalised
CONTACT_M = 0.01  # ground-truth sole bottom below this height...
STILL_M_PER_FRAME = 0.002  # ...and moving less than this per frame: the foot stands


@dataclass(frozen=True, kw_only=True)
class RecipeConfig:
    steps: int = 5000  # the schedule is defined over this many steps
    batch_size: int = 32
    lr: float = 4e-4
    lr_warmup_steps: int = 200
    weight_decay: float = 1e-4
    teacher_frac: float = 0.3  # teacher-forcing warm-up
    decay_frac: float = 0.4  # then linear decay of p(ground-truth prefix)
    p_gt_min: float = 0.5
    rollout_chunks: int = 3  # extended horizon K (chunks per window)
    rollout_sample_steps: int = 2
    prefix_noise_std: float = 0.05  # in normalised units, per sample U(0, std)
    text_dropout: float = 0.1
    target_dropout: float = 0.1
    transition_prob: float = 0.2
    start_stop_weight: float = 4.0  # gait-start/stop windows drawn this much more often
    corpus_mix: tuple[float, ...] = ()  # share of the draws per corpus directory (): by size
    w_vel: float = 1.0
    w_acc: float = 1.0
    w_contact: float = 1.0
    ckpt_every: int = 250
    log_every: int = 10
    val_windows: int = 96
    representation: str = "compact"  # or "dense" (ablation, rbfm_sdk.training.dense)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "rollout_chunks", "ckpt_every", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"RecipeConfig.{name} = {getattr(self, name)}: must be >= 1")
        if self.start_stop_weight <= 0.0:
            raise ValueError(f"RecipeConfig.start_stop_weight = {self.start_stop_weight}: "
                             "must be > 0")
        if self.representation not in ("compact", "dense"):
            raise ValueError(f"RecipeConfig.representation = {self.representation!r}: "
                             "must be 'compact' or 'dense'")
        for name in ("p_gt_min", "text_dropout", "target_dropout", "transition_prob",
                     "teacher_frac", "decay_frac"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"RecipeConfig.{name} = {getattr(self, name)}: must be in [0, 1]")

    def p_gt(self, step: int) -> float:
        """Probability of a ground-truth prefix at ``step`` (1 during teacher forcing)."""
        if self.rollout_chunks < 2:
            return 1.0
        warm = self.teacher_frac * self.steps
        u = (step - warm) / max(1.0, self.decay_frac * self.steps)
        return float(1.0 - (1.0 - self.p_gt_min) * np.clip(u, 0.0, 1.0))

    def lr_at(self, step: int) -> float:
        warm = min(1.0, (step + 1) / max(1, self.lr_warmup_steps))
        cos = 0.5 * (1 + np.cos(np.pi * min(1.0, step / self.steps)))
        return float(self.lr * warm * (0.1 + 0.9 * cos))


@dataclass(frozen=True, kw_only=True)
class Progress:
    step: int
    total: int
    elapsed_s: float
    loss: float
    p_gt: float
    val_loss: float | None
    checkpoint: str | None


class PlannerTrainer:
    """Owns the model, optimiser, sampler and RNGs of one training run in ``out_dir``."""

    def __init__(self, corpus_dir: str | Path | Sequence[str | Path], out_dir: str | Path,
                 recipe: RecipeConfig, model_cfg: PlannerConfig, encoder: Encoder,
                 robot: str = "g1_29dof") -> None:
        self.recipe, self.cfg = recipe, model_cfg
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        corpus = load_corpus(corpus_dir)
        self.sampler = WindowSampler(corpus, "train", prefix_len=model_cfg.prefix_len,
                                     chunk_len=model_cfg.chunk_len,
                                     n_chunks=recipe.rollout_chunks,
                                     transition_prob=recipe.transition_prob,
                                     start_stop_weight=recipe.start_stop_weight,
                                     corpus_mix=tuple(recipe.corpus_mix))
        val_split = "val" if len(corpus.indices("val")) else "train"  # tiny corpora
        self.val_sampler = WindowSampler(corpus, val_split, prefix_len=model_cfg.prefix_len,
                                         chunk_len=model_cfg.chunk_len, n_chunks=1)
        self.texts = TextBank.for_corpus(corpus, encoder, self.out / "text_embeddings.npz")
        torch.manual_seed(recipe.seed)
        self.net = PlannerNet(model_cfg)
        self.opt = torch.optim.AdamW(self.net.parameters(), lr=recipe.lr,
                                     weight_decay=recipe.weight_decay)
        self.rng = np.random.default_rng(recipe.seed)
        self.step = 0
        self.elapsed_s = 0.0
        self._set_normalization(np.random.default_rng(recipe.seed + 1))
        self.renormalized: list[int] = []  # set by init_from
        self.val_batch = self.val_sampler.sample(recipe.val_windows,
                                                 np.random.default_rng(recipe.seed + 2))
        self.log = LossLog(self.out / "loss.csv")
        self.feet = FootKinematics(load_robot_config(robot)) if recipe.w_contact > 0 else None

    # ------------------------------------------------------------------ setup

    def _data_stats(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Per-dimension mean and std (floored at ``MIN_STD``) of 512 training windows."""
        b = self.sampler.sample(512, rng)
        seq = self._enc(torch.from_numpy(np.concatenate([b.prefix, b.future], axis=1)))
        flat = seq.double().numpy().reshape(-1, seq.shape[-1])
        return flat.mean(0), np.maximum(flat.std(0), MIN_STD)

    def _set_normalization(self, rng: np.random.Generator) -> None:
        mean, std = self._data_stats(rng)
        self.net.set_normalization(torch.tensor(mean, dtype=torch.float32),
                                   torch.tensor(std, dtype=torch.float32), min_std=MIN_STD)

    # ------------------------------------------------------------------ pieces

    def _enc(self, seq36: Tensor) -> Tensor:
        """Compact frames ``(B, T, 36)`` → the model's representation."""
        if self.recipe.representation == "dense":
            return dense.to_dense(seq36.float())
        return seq36.float()

    def _conditions(self, batch: WindowBatch, k: int, ref_w: Tensor, drop: bool
                    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Text embedding, text mask, target (heading frame of ``ref_w``), target mask."""
        r = self.recipe
        emb = torch.from_numpy(self.texts.lookup([t[k] for t in batch.texts]))
        b = batch.size
        text_mask = torch.ones(b, dtype=torch.bool)
        target_mask = torch.from_numpy(batch.has_target[:, k].copy())
        if drop:
            text_mask &= torch.from_numpy(self.rng.random(b) >= r.text_dropout)
            target_mask &= torch.from_numpy(self.rng.random(b) >= r.target_dropout)
        target = tf.point_to_heading(torch.from_numpy(batch.target[:, k]), ref_w)
        return emb, text_mask, target * target_mask[:, None], target_mask

    @torch.no_grad()
    def _sample(self, prefix: Tensor, cond: tuple[Tensor, Tensor, Tensor, Tensor],
                steps: int) -> Tensor:
        """Plain conditional DDIM (η = 0) in physical units, ``(B, C, 36)``."""
        net = self.net
        tokens, mask = net.encode_conditions(*cond)
        pn = net.normalize(prefix)
        x = torch.randn(prefix.shape[0], self.cfg.chunk_len, self.cfg.frame_dim)  # model dims
        ts = ddim_timesteps(self.cfg.train_steps, steps)
        ac = net.alphas_cumprod
        for i, t in enumerate(ts):
            x0 = net.denoise(x, t.expand(x.shape[0]), pn, tokens, mask)
            if i + 1 < len(ts):
                ab, ab_prev = ac[t], ac[ts[i + 1]]
                eps = (x - ab.sqrt() * x0) / (1 - ab).sqrt()
                x = ab_prev.sqrt() * x0 + (1 - ab_prev).sqrt() * eps
            else:
                x = x0
        out = net.denormalize(x)
        q = out[..., 3:7] / out[..., 3:7].norm(dim=-1, keepdim=True).clamp_min(1e-8)
        return torch.cat([out[..., :3], q, out[..., 7:]], dim=-1)

    def _rollout_prefix(self, batch: WindowBatch, k: int) -> Tensor:
        """The model's own prefix for chunk ``k``: ``k`` generated chunks from the GT start,
        re-canonicalised each time; returned in its own newest frame's heading frame."""
        p = self.cfg.prefix_len
        seq = torch.from_numpy(batch.prefix).double()  # window frame
        for j in range(k):
            ref = seq[:, -1]
            local = self._enc(tf.to_heading(seq[:, -p:], ref))
            cond = self._conditions(batch, j, ref.float(), drop=False)
            chunk = dense.to_compact(self._sample(local, cond, self.recipe.rollout_sample_steps))
            seq = torch.cat([seq, tf.from_heading(chunk.double(), ref)], dim=1)
        return tf.to_heading(seq[:, -p:], seq[:, -1]).float()

    def losses(self, batch: WindowBatch, k: int, use_roll: Tensor, noise_std: Tensor,
               drop: bool = True) -> dict[str, Tensor]:
        """Recipe losses for chunk ``k`` of ``batch`` (``use_roll`` rows: self-rollout)."""
        p, c = self.cfg.prefix_len, self.cfg.chunk_len
        full = torch.from_numpy(np.concatenate([batch.prefix, batch.future], 1)).double()
        end = p + k * c
        ref = full[:, end - 1]
        gt_prefix = tf.to_heading(full[:, end - p:end], ref).float()
        x0 = tf.to_heading(full[:, end:end + c], ref).float()
        prefix = gt_prefix
        if k > 0 and bool(use_roll.any()):
            prefix = torch.where(use_roll[:, None, None], self._rollout_prefix(batch, k),
                                 gt_prefix)
        net = self.net
        cond = self._conditions(batch, k, ref.float(), drop=drop)
        frames_prefix, frames_x0 = prefix, x0
        both = self._enc(torch.cat([prefix, x0], dim=1))
        prefix, x0 = both[:, :p], both[:, p:]
        pn_clean = net.normalize(prefix)
        pn = pn_clean + noise_std[:, None, None] * torch.randn_like(pn_clean)
        x0n = net.normalize(x0)
        t = torch.randint(0, self.cfg.train_steps, (x0.shape[0],))
        x_t = net.q_sample(x0n, t, torch.randn_like(x0n))
        x0_hat = net(x_t, t, pn, *cond)
        l_diff = ((x0_hat - x0n) ** 2).mean()
        seq_hat = torch.cat([pn_clean[:, -2:], x0_hat], dim=1)
        seq = torch.cat([pn_clean[:, -2:], x0n], dim=1)
        l_vel = ((seq_hat.diff(dim=1) - seq.diff(dim=1)) ** 2).mean()
        l_acc = ((seq_hat.diff(n=2, dim=1) - seq.diff(n=2, dim=1)) ** 2).mean()
        r = self.recipe
        out = {"loss": l_diff + r.w_vel * l_vel + r.w_acc * l_acc, "l_diff": l_diff,
               "l_vel": l_vel, "l_acc": l_acc}
        if self.feet is not None:
            pred = dense.to_compact(net.denormalize(x0_hat)) if r.representation == "dense" \
                else net.denormalize(x0_hat)
            out["l_contact"] = self._contact_loss(frames_prefix[:, -1:], frames_x0, pred)
            out["loss"] = out["loss"] + r.w_contact * out["l_contact"]
        return out

    def _contact_loss(self, last: Tensor, x0: Tensor, pred: Tensor) -> Tensor:
        """Squared sole velocity (m/s)² of ``pred`` ``(B, C, 36)`` on the ground truth
        ``x0``'s stance feet, from the prefix's ``last`` frame ``(B, 1, 36)`` on."""
        assert self.feet is not None
        with torch.no_grad():
            gt = self.feet(torch.cat([last, x0], dim=1))  # (B, C+1, 2, 4, 3)
            low = gt[..., 2].amin(dim=-1) < CONTACT_M  # (B, C+1, 2)
            still = (gt[:, 1:] - gt[:, :-1]).norm(dim=-1).amax(dim=-1) < STILL_M_PER_FRAME
            stance = low[:, 1:] & low[:, :-1] & still  # (B, C, 2)
        soles = self.feet(torch.cat([last, pred], dim=1))
        speed2 = ((soles[:, 1:] - soles[:, :-1]) * FPS).pow(2).sum(dim=-1).mean(dim=-1)
        return (speed2 * stance).sum() / stance.sum().clamp_min(1)

    # ------------------------------------------------------------------ loop

    def train_step(self) -> dict[str, float]:
        r = self.recipe
        batch = self.sampler.sample(r.batch_size, self.rng)
        p_gt = r.p_gt(self.step)
        use_roll = torch.from_numpy(self.rng.random(r.batch_size) >= p_gt)
        k = int(self.rng.integers(1, r.rollout_chunks)) if bool(use_roll.any()) else 0
        noise_std = torch.from_numpy(self.rng.random(r.batch_size) * r.prefix_noise_std).float()
        for g in self.opt.param_groups:
            g["lr"] = r.lr_at(self.step)
        self.net.train()
        out = self.losses(batch, k, use_roll, noise_std)
        self.opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), 1.0)
        self.opt.step()
        self.step += 1
        vals = {key: float(v.detach()) for key, v in out.items()}
        vals.update(p_gt=p_gt, lr=r.lr_at(self.step - 1), rollout_k=float(k))
        return vals

    @torch.no_grad()
    def val_loss(self) -> float:
        """Teacher-forced x0 MSE on fixed validation windows and fixed noise."""
        state = torch.random.get_rng_state()
        torch.manual_seed(12345)
        self.net.eval()
        b = self.val_batch
        out = self.losses(b, 0, torch.zeros(b.size, dtype=torch.bool),
                          torch.zeros(b.size), drop=False)
        torch.random.set_rng_state(state)
        return float(out["l_diff"])

    def save(self) -> Path:
        ckpt = save_checkpoint(self.out / "planner.pt", "planner", self.cfg, self.net,
                               extra={"step": self.step, "recipe": asdict(self.recipe)})
        save_state(self.out / "train_state.pt", step=self.step, elapsed_s=self.elapsed_s,
                   net=self.net, opt=self.opt, rng=self.rng, recipe=asdict(self.recipe),
                   model_cfg=self.cfg.to_dict())
        self.log.plot(self.out / "loss.png")
        return ckpt

    def init_from(self, checkpoint: str | Path) -> None:
        """Start from a planner checkpoint's weights (and its normalisation): fine-tuning
        with this run's recipe and schedule from step 0. The model configs must match.
        ``checkpoint`` may be a bundle directory: its frozen planner's weights are read back."""
        from rbfm_sdk.models.checkpoint import read_checkpoint

        cfg, state = read_checkpoint(checkpoint, "planner")
        # the target lead is the corpus's labelling, not the network's shape: a fine-tune
        # may change it
        if replace(PlannerConfig.from_dict(cfg), target_lead_s=self.cfg.target_lead_s) \
                != self.cfg:
            raise ValueError(f"{checkpoint}: its model config {cfg} differs from this run's "
                             f"{self.cfg.to_dict()}")
        self.net.load_state_dict(state)
        self.renormalized = self._renormalize_outliers()

    def _renormalize_outliers(self) -> list[int]:
        """Give the dimensions that this run's data moves far outside the checkpoint's
        normalisation (mean more than ``RENORM_Z`` of its std away, or std ``RENORM_Z`` times
        wider) this data's statistics; returns them. A checkpoint trained on data that never
        moved a joint holds that joint's std at the floor, and data whose pose differs there
        by a few centi-radians then reads 15 σ off (the demo planner on the expert corpora:
        both wrist rolls, a starting loss of 8.6 against 0.04). The other dimensions keep the
        statistics the weights were trained with."""
        mean, std = self._data_stats(np.random.default_rng(self.recipe.seed + 1))
        old_mean = self.net.state_mean.double().numpy()
        old_std = self.net.state_std.double().numpy()
        far = (np.abs(mean - old_mean) > RENORM_Z * old_std) | (std > RENORM_Z * old_std)
        if far.any():
            new_mean = np.where(far, mean, old_mean)
            new_std = np.where(far, std, old_std)
            self.net.set_normalization(torch.tensor(new_mean, dtype=torch.float32),
                                       torch.tensor(new_std, dtype=torch.float32),
                                       min_std=MIN_STD)
        return [int(i) for i in np.flatnonzero(far)]

    def resume(self) -> None:
        st = load_state(self.out / "train_state.pt", self.net, self.opt, self.rng,
                        recipe=asdict(self.recipe), model_cfg=self.cfg.to_dict(),
                        recipe_defaults=ADDED_RECIPE_FIELDS)
        self.step, self.elapsed_s = st["step"], st["elapsed_s"]
        self.log.truncate(self.step)

    def run(self, minutes: float | None = None,
            on_progress: Callable[[Progress], None] | None = None) -> Progress:
        """Train until ``recipe.steps`` or ``minutes`` of wall time (then checkpoint)."""
        r = self.recipe
        t0 = time.monotonic()
        base = self.elapsed_s
        last = Progress(step=self.step, total=r.steps, elapsed_s=base, loss=float("nan"),
                        p_gt=r.p_gt(self.step), val_loss=None, checkpoint=None)
        while self.step < r.steps:
            vals = self.train_step()
            self.elapsed_s = base + time.monotonic() - t0
            timeout = minutes is not None and time.monotonic() - t0 >= 60.0 * minutes
            ckpt = None
            val = None
            if self.step % r.ckpt_every == 0 or self.step == r.steps or timeout:
                val = self.val_loss()
                ckpt = str(self.save_after_log(vals, val))
            elif self.step % r.log_every == 0:
                self.log.append(self.step, self.elapsed_s, vals, None)
            last = Progress(step=self.step, total=r.steps, elapsed_s=self.elapsed_s,
                            loss=vals["loss"], p_gt=vals["p_gt"], val_loss=val,
                            checkpoint=ckpt)
            if on_progress is not None:
                on_progress(last)
            if timeout:
                break
        return last

    def save_after_log(self, vals: dict[str, float], val: float) -> Path:
        self.log.append(self.step, self.elapsed_s, vals, val)
        return self.save()


def default_encoder() -> Encoder:
    """The SDK's text encoder (all-MiniLM-L6-v2) as a batch function."""
    from rbfm_sdk.text import MiniLMTextEncoder

    enc = MiniLMTextEncoder(cache_size=4096)
    return lambda texts: np.stack([enc.encode(t) for t in texts])


def hash_encoder(dim: int = 384) -> Encoder:
    """Deterministic unit vectors per text (sha256-seeded): no semantics, for smoke runs and
    tests where the MiniLM package is not installed."""
    import hashlib

    def encode(texts: list[str]) -> np.ndarray:
        out = []
        for t in texts:
            seed = int.from_bytes(hashlib.sha256(t.encode()).digest()[:8], "little")
            v = np.random.default_rng(seed).normal(size=dim)
            out.append(v / np.linalg.norm(v))
        return np.array(out, dtype=np.float32)
    return encode


def describe(trainer: PlannerTrainer) -> dict[str, Any]:
    return {"train_windows": trainer.sampler.n_windows,
            "val_windows": trainer.val_sampler.n_windows, "texts": len(trainer.texts),
            "params": sum(p.numel() for p in trainer.net.parameters())}
