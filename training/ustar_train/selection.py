"""Checkpoint selection: which epoch of a training stage is kept.

One rule, read by training (which applies it) and by the model card (which names it):
`loss` (the paper's), `rollout` and `balanced` (`SELECT_NOTE`).
"""

from __future__ import annotations

SELECTIONS = ("loss", "rollout", "balanced")
BALANCED_TOL = 0.10  # `balanced`: candidates within 10 % of the stage's lowest validation loss
SELECT_NOTE = ("loss: each stage keeps its epoch with the lowest weighted validation loss (the paper's "
               "rule); rollout: the mean stages keep the epoch with the lowest geometric mean, over the "
               "validation flights, of the whole-flight rollout position RMSE, a later stage's weights "
               "only where they beat those it started from (best epoch 0: it kept them); balanced: as "
               f"rollout, among the epochs whose validation loss is within {BALANCED_TOL:.0%} of the stage's "
               "lowest; the uncertainty-only stages, which leave the mean alone, always select by loss")


def choose(cands: list[tuple[int, float, float, dict]], mode: str) -> tuple[int, float, float, dict]:
    """The kept candidate (epoch, validation loss, rollout score, weights) under `mode`
    (SELECT_NOTE); the earliest wins a tie."""
    if mode == "loss":
        return min(cands, key=lambda c: c[1])
    if mode == "balanced":
        vmin = min(c[1] for c in cands)
        cands = [c for c in cands if c[1] <= (1.0 + BALANCED_TOL) * vmin]
    return min(cands, key=lambda c: c[2])
