"""Losses: winner-takes-all prediction (Laplace NLL or smooth L1) + score cross-entropy, and recovery L1.

Shapes: B samples, K modes, T_f future steps, N_a agents, T_p history steps. Every mean runs over the
entries that count (valid future steps of samples with a reference; valid ground-truth history steps),
so padding and unobserved truth never contribute.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class LossTerms:
    """The scalar terms of one batch (``total`` is what is minimised)."""

    total: torch.Tensor
    prediction: torch.Tensor
    classification: torch.Tensor
    recovery: torch.Tensor

    def as_floats(self) -> dict[str, float]:
        """The terms as Python floats (``loss``, ``prediction_loss``, ``score_loss``, ``recovery_loss``)."""
        return {
            "loss": float(self.total.detach()),
            "prediction_loss": float(self.prediction.detach()),
            "score_loss": float(self.classification.detach()),
            "recovery_loss": float(self.recovery.detach()),
        }


def winner_modes(trajectory: torch.Tensor, future: torch.Tensor, future_valid: torch.Tensor) -> torch.Tensor:
    """(B,) index of the mode with the smallest average displacement over valid future steps.

    Args:
        trajectory: (B, K, T_f, 2) predicted positions [m].
        future: (B, T_f, 2) true future positions [m].
        future_valid: (B, T_f) bool.
    """
    error = torch.linalg.norm(trajectory - future.unsqueeze(1), dim=-1)  # (B, K, T_f)
    weights = future_valid.unsqueeze(1).to(error.dtype)
    ade = (error * weights).sum(-1) / weights.sum(-1).clamp(min=1.0)
    return ade.argmin(dim=1)


def prediction_loss(
    trajectory: torch.Tensor,
    scale: torch.Tensor,
    logits: torch.Tensor,
    future: torch.Tensor,
    future_valid: torch.Tensor,
    sample_valid: torch.Tensor,
    kind: str = "laplace",
) -> tuple[torch.Tensor, torch.Tensor]:
    """(regression, classification) losses of the winning modes, averaged over counted samples.

    Args:
        trajectory: (B, K, T_f, 2) predicted positions [m].
        scale: (B, K, T_f, 2) Laplace scales b > 0 [m].
        logits: (B, K) mode scores.
        future: (B, T_f, 2) true future positions [m].
        future_valid: (B, T_f) bool.
        sample_valid: (B,) bool, the samples counted.
        kind: ``laplace`` (NLL of the winner: |x - mu| / b + log 2b, per coordinate) or ``smooth_l1``.
    """
    counted = sample_valid & future_valid.any(dim=1)
    winner = winner_modes(trajectory, future, future_valid)
    batch = torch.arange(trajectory.shape[0], device=trajectory.device)
    best, best_scale = trajectory[batch, winner], scale[batch, winner]  # (B, T_f, 2)
    if kind == "laplace":
        per_point = (torch.abs(best - future) / best_scale + torch.log(2.0 * best_scale)).sum(-1)
    else:
        per_point = F.smooth_l1_loss(best, future, reduction="none").sum(-1)
    weights = future_valid.to(per_point.dtype)
    per_sample = (per_point * weights).sum(-1) / weights.sum(-1).clamp(min=1.0)
    ce = F.cross_entropy(logits, winner, reduction="none")
    denominator = counted.sum().clamp(min=1).to(per_sample.dtype)
    return (per_sample * counted).sum() / denominator, (ce * counted).sum() / denominator


def recovery_loss(
    recovered: torch.Tensor, history: torch.Tensor, history_valid: torch.Tensor
) -> torch.Tensor:
    """Mean L1 of the recovered history (B, N_a, T_p, 4) against the truth over valid truth steps only."""
    weights = history_valid.unsqueeze(-1).to(recovered.dtype)
    return (torch.abs(recovered - history) * weights).sum() / (weights.sum() * recovered.shape[-1]).clamp(
        min=1.0
    )


def total_loss(
    outputs: dict[str, torch.Tensor], batch: dict, *, kind: str = "laplace", recovery_weight: float = 1.0
) -> LossTerms:
    """Prediction + classification + recovery_weight x recovery (recovery 0 without the module)."""
    regression, classification = prediction_loss(
        outputs["trajectory"],
        outputs["scale"],
        outputs["logits"],
        batch["future"],
        batch["future_valid"],
        batch["sample_valid"],
        kind,
    )
    if "recovered" in outputs:
        recovery = recovery_loss(outputs["recovered"], batch["history"], batch["history_valid"])
    else:
        recovery = torch.zeros((), dtype=regression.dtype)
    return LossTerms(
        regression + classification + recovery_weight * recovery, regression, classification, recovery
    )
