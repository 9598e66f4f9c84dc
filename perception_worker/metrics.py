"""Pose metrics: ADD, ADD-S, rotation/translation error, and DOPE's AUC of ADD up to 10 cm.

Definitions follow the BOP toolkit (``pose_error.add``/``adi``/``re``/``te``) and DOPE's
``evaluate/make_graphs.py`` (thresholds ``arange(0, 0.1, 0.1/300)``, trapezoid / 0.1).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def _posed(R: np.ndarray, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return np.asarray(pts, float) @ np.asarray(R, float).T + np.asarray(t, float).reshape(3)


def add(
    R_est: np.ndarray, t_est: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray, pts: np.ndarray
) -> float:
    """Mean distance between corresponding model points under the two poses (m)."""
    return float(
        np.mean(np.linalg.norm(_posed(R_est, t_est, pts) - _posed(R_gt, t_gt, pts), axis=1))
    )


def add_s(
    R_est: np.ndarray, t_est: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray, pts: np.ndarray
) -> float:
    """ADD-S / ADI: mean distance from each true point to the nearest estimated point (m)."""
    d, _ = cKDTree(_posed(R_est, t_est, pts)).query(_posed(R_gt, t_gt, pts), k=1)
    return float(np.mean(d))


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> float:
    """The angle (degrees) of the rotation between an estimated and a true rotation matrix."""
    c = (np.trace(np.asarray(R_est) @ np.asarray(R_gt).T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def translation_error(t_est: np.ndarray, t_gt: np.ndarray) -> float:
    """The Euclidean distance between an estimated and a true position."""
    return float(
        np.linalg.norm(np.asarray(t_est, float).reshape(3) - np.asarray(t_gt, float).reshape(3))
    )


def auc_add(errors_m: np.ndarray, max_threshold_m: float = 0.1, n_steps: int = 300) -> float:
    """Area under the accuracy-vs-threshold curve, exactly as DOPE computes it.

    Failed estimates should be passed as ``inf`` (they count as wrong at every threshold).
    With DOPE's ``arange`` the last threshold is 0.1 − 0.1/300, so a perfect run scores
    299/300, not 1.
    """
    e = np.asarray(errors_m, float).reshape(-1)
    if e.size == 0:
        return float("nan")
    e = np.where(np.isnan(e), np.inf, e)
    dx = max_threshold_m / n_steps
    thresholds = np.arange(0.0, max_threshold_m, dx)
    acc = (e[None, :] <= thresholds[:, None]).mean(axis=1)
    return float(np.trapezoid(acc, dx=dx) / max_threshold_m)


def accuracy_at(errors_m: np.ndarray, threshold_m: float) -> float:
    """The fraction of errors at or below ``threshold_m`` (NaN, a failed estimate, misses)."""
    e = np.asarray(errors_m, float).reshape(-1)
    return float(np.mean(np.nan_to_num(e, nan=np.inf) <= threshold_m)) if e.size else float("nan")
