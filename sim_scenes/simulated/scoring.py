"""How close an arrangement is to a person's ideal, and the proxy rating derived from it."""

from __future__ import annotations

import math

import numpy as np

from sim_scenes.dataset import Placement


def arrangement_error_cm(predicted: list[Placement], truth: list[Placement], objects: list[str] | None = None) -> float:
    """Mean Euclidean (x, y) distance in centimetres between the two arrangements' positions of
    `objects` (default: every object placed in `truth`). An object missing or unplaced in
    `predicted` is an error (ValueError): a method must place everything it is asked to."""
    pred = {p.object: p for p in predicted}
    targets = objects if objects is not None else [t.object for t in truth if t.placed]
    true = {t.object: t for t in truth}
    distances = []
    for oid in targets:
        if oid not in pred or not pred[oid].placed:
            raise ValueError(f"object {oid!r} is not placed in the predicted arrangement")
        distances.append(math.hypot(pred[oid].x - true[oid].x, pred[oid].y - true[oid].y))
    return 100.0 * float(np.mean(distances)) if distances else 0.0


PROXY_RATING_SCALE_CM = 10.0


def proxy_rating(error_cm: float, scale_cm: float = PROXY_RATING_SCALE_CM) -> float:
    """Stand-in for a simulated participant's 0-10 tidiness rating of an arrangement:
    `10 * exp(-error_cm / scale_cm)`, where `error_cm` is the arrangement's mean position error
    against the participant's ideal (`arrangement_error_cm`). 0 cm -> 10; with the default
    scale of 10 cm: 2 cm -> 8.2, 5 cm -> 6.1, 10 cm -> 3.7, 20 cm -> 1.4, never below 0.
    Monotone and smooth, so it ranks methods exactly as mean error does; its absolute values
    are a modelling choice, not calibrated against people (docs/simulated-participants.md)."""
    if not math.isfinite(error_cm) or error_cm < 0:
        raise ValueError(f"error_cm must be a finite, non-negative number, got {error_cm!r}")
    return float(10.0 * math.exp(-error_cm / scale_cm))
