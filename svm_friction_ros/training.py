"""Fit the SVR on training pairs and say how good the fit is — the trainer node's ROS-free half."""
from __future__ import annotations

from dataclasses import asdict, dataclass
import json
import time

import numpy as np

from svm_friction_ros.identification import Pairs, reduce_pairs
from svm_friction_ros.svr import SplineSVR

JUMP_HALF_WIDTH = 0.05
"""|v| below this is the friction jump, where no smooth fit can meet (15); fit errors are also
reported away from it."""


@dataclass(frozen=True)
class FitError:
    """Fit error on a set of pairs: everywhere, and away from the jump at v = 0."""

    rms: float
    max: float  # noqa: A003 (the field name of the API)
    max_away_from_jump: float

    @classmethod
    def of(cls, model: SplineSVR, pairs: Pairs) -> "FitError":
        residual = np.abs(model.predict(pairs.velocity) - pairs.friction)
        away = np.abs(pairs.velocity) > JUMP_HALF_WIDTH
        return cls(float(np.sqrt(np.mean(residual ** 2))), float(residual.max()),
                   float(residual[away].max()) if away.any() else float("nan"))


@dataclass(frozen=True)
class TrainingReport:
    """What a user wants to know about a fit: data, size, accuracy on all pairs, cost."""

    source: str
    pairs_extracted: int
    samples_used: int
    support_vectors: int
    C: float
    epsilon: float
    error_on_training_set: FitError
    error_on_all_pairs: FitError
    solve_time_s: float

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    def to_text(self) -> str:
        used, full = self.error_on_training_set, self.error_on_all_pairs
        return "\n".join([
            f"source            {self.source}",
            f"pairs extracted   {self.pairs_extracted}",
            f"samples used      {self.samples_used}",
            f"support vectors   {self.support_vectors} (on or outside the epsilon-tube)",
            f"C, epsilon        {self.C:g}, {self.epsilon:g}",
            f"fit error (training set)  rms {used.rms:.3e}  max {used.max:.3e}  "
            f"max |v|>{JUMP_HALF_WIDTH} {used.max_away_from_jump:.3e}",
            f"fit error (all pairs)     rms {full.rms:.3e}  max {full.max:.3e}  "
            f"max |v|>{JUMP_HALF_WIDTH} {full.max_away_from_jump:.3e}",
            f"solve time        {self.solve_time_s:.3f} s",
        ])


def train(pairs: Pairs, C: float = 1e5, epsilon: float = 1e-4, bins: int = 0,
          decimate: int = 1) -> tuple[SplineSVR, TrainingReport]:
    """
    Reduce the pairs as asked, fit, and report the error.

    The error both on what was fitted and on every extracted pair, so the cost of binning or
    decimation is visible.
    """
    used = reduce_pairs(pairs, bins=bins, decimate=decimate)
    started = time.perf_counter()
    model = SplineSVR(C=C, epsilon=epsilon).fit(used.velocity, used.friction)
    solve_time = time.perf_counter() - started
    report = TrainingReport(
        source=used.source, pairs_extracted=len(pairs), samples_used=len(used),
        support_vectors=model.n_on_tube_, C=C, epsilon=epsilon,
        error_on_training_set=FitError.of(model, used),
        error_on_all_pairs=FitError.of(model, pairs),
        solve_time_s=solve_time)
    return model, report
