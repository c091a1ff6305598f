"""Aggregates over seeds: interquartile mean (IQM) with stratified-bootstrap confidence intervals,
computed by ``rliable`` (Agarwal et al. 2021, the estimates RL papers report), final and
area-under-curve scores of each run, and seeds' curves put on one grid of x values.

Scores are arrays ``[runs, tasks]`` as rliable takes them; a comparison here is one environment
(or one dataset), so ``tasks`` is 1 and the stratified bootstrap resamples the seeds.
"""
from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


def on_common_grid(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray] | None:
    """Seeds' curves on one grid: every x value inside the range all curves cover; a curve that was
    not evaluated at one of them (runs on other schedules) is linearly interpolated there, with a
    warning. ``(x [n], y [runs, n])``, or None when the ranges do not overlap."""
    lo, hi = max(x[0] for x, _ in curves), min(x[-1] for x, _ in curves)
    if lo > hi:
        return None
    grid = np.unique(np.concatenate([x[(x >= lo) & (x <= hi)] for x, _ in curves]))
    if any(np.setdiff1d(grid, x).size for x, _ in curves):
        log.warning("runs were evaluated at different points: curves interpolated on %d shared points",
                    grid.size)
    return grid, np.stack([np.interp(grid, x, y) for x, y in curves])


def final_scores(y: np.ndarray) -> np.ndarray:
    """Each run's value at the last shared point: ``[runs]``."""
    return y[:, -1]


def auc_scores(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Each run's area under its curve divided by the x span (the curve's mean height, trapezoid
    rule; the value itself for a single point): ``[runs]``, in the metric's units."""
    if x.size == 1:
        return y[:, 0].copy()
    trapezoid = getattr(np, "trapezoid", None) or np.trapz  # numpy < 2 names it trapz
    return trapezoid(y, x, axis=1) / (x[-1] - x[0])


@dataclass
class Estimate:
    """An aggregate over runs: the IQM, its confidence interval, and the plain mean."""
    iqm: float
    low: float
    high: float
    mean: float
    runs: int

    def as_dict(self) -> dict:
        return {"iqm": self.iqm, "ci_low": self.low, "ci_high": self.high, "mean": self.mean,
                "runs": self.runs}


def _estimates(scores: np.ndarray, func, reps: int, confidence: float, seed: int):
    from rliable import library as rly
    logging.getLogger("absl").setLevel(logging.WARNING)  # rliable logs a line per estimate at INFO
    # rliable's bootstraps draw their resamples from the global np.random (its random_state reaches arch
    # only), so the global generator is seeded for the call and given back as it was
    saved = np.random.get_state()
    try:
        with warnings.catch_warnings():  # arch's notice that RandomState will give way to Generator
            warnings.simplefilter("ignore", FutureWarning)
            np.random.seed(seed)
            point, interval = rly.get_interval_estimates({"x": scores}, func, reps=reps,
                                                         confidence_interval_size=confidence,
                                                         random_state=np.random.RandomState(seed))
    finally:
        np.random.set_state(saved)
    return point["x"], interval["x"]


def _iqm(scores: np.ndarray) -> np.ndarray:
    from rliable import metrics
    return np.array([metrics.aggregate_iqm(scores)])


def _iqm_per_point(scores: np.ndarray) -> np.ndarray:
    from rliable import metrics
    return np.array([metrics.aggregate_iqm(scores[..., k]) for k in range(scores.shape[-1])])


def iqm_interval(values: np.ndarray, reps: int = 2000, confidence: float = 0.95, seed: int = 0) -> Estimate:
    """IQM over runs of one score per run, with rliable's stratified-bootstrap interval (percentile
    method, ``reps`` resamples, a fresh ``RandomState(seed)`` so the same inputs give the same
    interval)."""
    scores = np.asarray(values, dtype=np.float64).reshape(-1, 1)
    point, interval = _estimates(scores, _iqm, reps, confidence, seed)
    return Estimate(float(point[0]), float(interval[0, 0]), float(interval[1, 0]), float(scores.mean()),
                    int(scores.shape[0]))


def iqm_band(y: np.ndarray, reps: int = 500, confidence: float = 0.95,
             seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The IQM curve over runs (``y [runs, n]``) and its pointwise stratified-bootstrap interval,
    as rliable draws sample-efficiency curves: ``(iqm [n], low [n], high [n])``."""
    point, interval = _estimates(y[:, None, :], _iqm_per_point, reps, confidence, seed)  # [runs, 1, n]
    return point, interval[0], interval[1]
