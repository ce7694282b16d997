"""Files of a training run: text-embedding cache, loss log (CSV + PNG), resumable state."""

from __future__ import annotations

import csv
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rbfm_sdk.errors import RbfmError
from rbfm_sdk.training.corpus import Corpus

LOG_FIELDS = ("step", "elapsed_s", "loss", "l_diff", "l_vel", "l_acc", "l_contact", "p_gt", "lr",
              "rollout_k", "val_loss")


class TrainingStateError(RbfmError, ValueError):
    """A run directory cannot be resumed (missing state, other recipe or model)."""


class TextBank:
    """Every text of a corpus → its embedding, computed once and cached in a ``.npz``."""

    def __init__(self, texts: list[str], emb: np.ndarray) -> None:
        self.index = {t: i for i, t in enumerate(texts)}
        self.emb = emb.astype(np.float32)
        self.dim = int(emb.shape[1])

    def __len__(self) -> int:
        return len(self.index)

    @classmethod
    def for_corpus(cls, corpus: Corpus, encoder: Callable[[list[str]], np.ndarray],
                   cache: Path) -> TextBank:
        texts = sorted({t for r in corpus.records for s in r["segments"] for t in s["texts"]})
        if cache.exists():
            with np.load(cache) as z:
                cached = [str(t) for t in z["texts"]]
                if cached == texts:
                    return cls(texts, z["emb"])
        emb = np.asarray(encoder(texts), dtype=np.float32)
        np.savez(cache, texts=np.array(texts), emb=emb)
        return cls(texts, emb)

    def lookup(self, texts: list[str]) -> np.ndarray:
        """``(len(texts), dim)`` float32; unknown texts raise KeyError naming them."""
        try:
            return self.emb[[self.index[t] for t in texts]]
        except KeyError as exc:
            raise KeyError(f"text {exc.args[0]!r} is not in the corpus text bank") from None


class LossLog:
    """Append-only CSV of training scalars with a PNG plot."""

    def __init__(self, path: Path) -> None:
        self.path = path
        if not path.exists():
            with path.open("w", newline="") as f:
                csv.writer(f).writerow(LOG_FIELDS)

    def append(self, step: int, elapsed_s: float, vals: dict[str, float],
               val_loss: float | None) -> None:
        row = [step, f"{elapsed_s:.2f}"] + [f"{vals.get(k, float('nan')):.6g}"
                                            for k in LOG_FIELDS[2:-1]]
        row.append("" if val_loss is None else f"{val_loss:.6g}")
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow(row)

    def rows(self) -> list[dict[str, str]]:
        with self.path.open(newline="") as f:
            return list(csv.DictReader(f))

    def truncate(self, step: int) -> None:
        """Drop rows logged after ``step`` (they are redone on resume)."""
        keep = [r for r in self.rows() if int(r["step"]) <= step]
        with self.path.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=LOG_FIELDS)
            w.writeheader()
            w.writerows(keep)

    def plot(self, png: Path) -> bool:
        """Write the loss curves; False when matplotlib is not installed."""
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ModuleNotFoundError:
            return False
        rows = self.rows()
        if not rows:
            return False
        step = np.array([float(r["step"]) for r in rows])
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        for key in ("loss", "l_diff", "l_vel", "l_acc"):
            axes[0].plot(step, [float(r[key]) for r in rows], label=key, lw=0.8)
        val = [(float(r["step"]), float(r["val_loss"])) for r in rows if r["val_loss"]]
        if val:
            axes[0].plot(*zip(*val, strict=True), "k.-", label="val l_diff")
        axes[0].set_yscale("log")
        axes[0].set_xlabel("step")
        axes[0].legend(fontsize=7)
        axes[1].plot(step, [float(r["p_gt"]) for r in rows], label="p(GT prefix)")
        axes[1].plot(step, np.array([float(r["lr"]) for r in rows]) /
                     max(1e-12, max(float(r["lr"]) for r in rows)), label="lr / max")
        axes[1].set_xlabel("step")
        axes[1].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(png, dpi=110)
        plt.close(fig)
        return True


def save_state(path: Path, *, step: int, elapsed_s: float, net: torch.nn.Module,
               opt: torch.optim.Optimizer, rng: np.random.Generator, recipe: dict[str, Any],
               model_cfg: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"step": step, "elapsed_s": elapsed_s, "net": net.state_dict(),
                "opt": opt.state_dict(), "np_rng": rng.bit_generator.state,
                "torch_rng": torch.random.get_rng_state(), "recipe": recipe,
                "model_cfg": model_cfg}, tmp)
    tmp.replace(path)


def load_state(path: Path, net: torch.nn.Module, opt: torch.optim.Optimizer,
               rng: np.random.Generator, *, recipe: dict[str, Any],
               model_cfg: dict[str, Any], recipe_defaults: dict[str, Any] | None = None
               ) -> dict[str, Any]:
    """Restore a run; the recipe and model config must match the saved ones (recipe fields
    added since the run was saved count as their ``recipe_defaults``)."""
    if not path.exists():
        raise TrainingStateError(f"{path}: no training state to resume from")
    st = torch.load(path, map_location="cpu", weights_only=True)
    st["recipe"] = {**(recipe_defaults or {}), **st["recipe"]}
    for key, now in (("recipe", recipe), ("model_cfg", model_cfg)):
        if st[key] != now:
            diff = sorted(k for k in set(now) | set(st[key]) if now.get(k) != st[key].get(k))
            raise TrainingStateError(f"{path}: {key} differs from the saved run in {diff}")
    net.load_state_dict(st["net"])
    opt.load_state_dict(st["opt"])
    rng.bit_generator.state = st["np_rng"]
    torch.random.set_rng_state(st["torch_rng"])
    return st
