"""Feature scaling as an explicit, saved step of a model (NaN-aware).

A :class:`FeatureScaler` is fitted on training frames and then applied, inside a model, to
every input, so ``predict`` takes raw features and the scaler travels with the model file (its
state is two plain numpy arrays, :meth:`FeatureScaler.to_arrays`).

Conventions
-----------
- ``X`` is ``(n_frames, n_features)`` float; NaN means missing and stays NaN (it is neither
  used to fit the centre/scale nor changed by :meth:`~FeatureScaler.transform`).
- ``transform(X) = (X - center_) / scale_`` column-wise; columns not in ``columns`` have
  ``center_ = 0`` and ``scale_ = 1`` (pass-through, e.g. a one-hot or categorical block).
- ``"standard"``: centre = mean, scale = standard deviation (population, ``ddof=0``).
  ``"robust"``: centre = median, scale = interquartile range / 1.349 (the standard deviation of
  a Gaussian, so both methods give comparable units). ``"none"``: identity.
- A column whose scale is 0 or undefined (constant, or no observed value) gets scale 1.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from activity.types import ActivityInputError, NotFittedError

__all__ = ["SCALE_METHODS", "FeatureScaler"]

SCALE_METHODS = ("standard", "robust", "none")
_IQR_TO_SD = 1.3489795003921634  # IQR of the standard normal (2 * Phi^-1(0.75))


class FeatureScaler:
    """Per-column affine scaling fitted on training frames (NaN-aware).

    Parameters
    ----------
    method : {"standard", "robust", "none"}
        See the module conventions.
    columns : sequence of int, optional
        Columns to scale (default: all); the others pass through unchanged.

    Attributes
    ----------
    center_ : ndarray, shape (n_features,)
    scale_ : ndarray, shape (n_features,)
        Both plain float64 arrays (saved by :meth:`to_arrays`).
    n_features_ : int

    Examples
    --------
    >>> s = FeatureScaler("standard").fit(X_train)       # doctest: +SKIP
    >>> Z = s.transform(X_test); X_back = s.inverse_transform(Z)  # doctest: +SKIP
    """

    def __init__(self, method: str = "standard", columns: Sequence[int] | None = None) -> None:
        if method not in SCALE_METHODS:
            raise ActivityInputError(
                f"FeatureScaler.method: expected one of {SCALE_METHODS}, got {method!r}")
        self.method = method
        self.columns = None if columns is None else tuple(int(c) for c in columns)

    # ---- helpers ---------------------------------------------------------------------
    @staticmethod
    def _check(X: Any, n_features: int | None) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2:
            raise ActivityInputError(
                f"FeatureScaler: expected a 2-D (n_frames, n_features) array, got shape {X.shape}")
        if n_features is not None and X.shape[1] != n_features:
            raise ActivityInputError(
                f"FeatureScaler: expected {n_features} features, found {X.shape[1]}")
        if np.isinf(X).any():
            raise ActivityInputError("FeatureScaler: expected finite values or NaN, found inf")
        return X

    def _need(self) -> None:
        if not hasattr(self, "scale_"):
            raise NotFittedError("FeatureScaler: not fitted (call fit first)")

    # ---- estimator -------------------------------------------------------------------
    def fit(self, X: np.ndarray) -> FeatureScaler:
        """Fit centre and scale on ``X`` (n_frames, n_features); NaN ignored. Returns self."""
        X = self._check(X, None)
        D = X.shape[1]
        cols = list(range(D)) if self.columns is None else list(self.columns)
        if cols and (min(cols) < 0 or max(cols) >= D):
            raise ActivityInputError(
                f"FeatureScaler.columns: expected indices in [0, {D}), got {self.columns}")
        center = np.zeros(D)
        scale = np.ones(D)
        if self.method != "none" and cols and X.shape[0]:
            Xc = X[:, cols]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
                if self.method == "standard":
                    c = np.nanmean(Xc, axis=0)
                    s = np.nanstd(Xc, axis=0)
                else:
                    q25, c, q75 = np.nanpercentile(Xc, [25.0, 50.0, 75.0], axis=0)
                    s = (q75 - q25) / _IQR_TO_SD
            center[cols] = np.where(np.isfinite(c), c, 0.0)
            # a constant column (or one without values, or a robust IQR of 0) keeps its units
            ok = np.isfinite(s) & (s > 1e-12 * np.maximum(1.0, np.abs(center[cols])))
            scale[cols] = np.where(ok, s, 1.0)
        self.center_ = center
        self.scale_ = scale
        self.n_features_ = int(D)
        return self

    def transform(self, X: np.ndarray) -> np.ndarray:
        """``(X - center_) / scale_``, shape of ``X``; NaN stays NaN; ``X`` is not modified."""
        self._need()
        X = self._check(X, self.n_features_)
        return (X - self.center_) / self.scale_

    def inverse_transform(self, Z: np.ndarray) -> np.ndarray:
        """``Z * scale_ + center_`` (the inverse of :meth:`transform`)."""
        self._need()
        Z = self._check(Z, self.n_features_)
        return Z * self.scale_ + self.center_

    def fit_transform(self, X: np.ndarray) -> np.ndarray:
        return self.fit(X).transform(X)

    # ---- persistence -----------------------------------------------------------------
    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """``(config (JSON-able), arrays {"center", "scale"})`` for an npz + JSON model file."""
        self._need()
        cfg = {"method": self.method, "columns": None if self.columns is None else list(self.columns),
               "n_features": self.n_features_}
        return cfg, {"center": self.center_.copy(), "scale": self.scale_.copy()}

    @classmethod
    def from_arrays(cls, config: dict[str, Any], arrays: dict[str, np.ndarray]) -> FeatureScaler:
        """Rebuild a scaler written by :meth:`to_arrays` (validated)."""
        try:
            s = cls(config["method"], config.get("columns"))
            center = np.asarray(arrays["center"], dtype=np.float64)
            scale = np.asarray(arrays["scale"], dtype=np.float64)
            n = int(config["n_features"])
        except KeyError as exc:
            raise ActivityInputError(f"FeatureScaler.from_arrays: missing entry {exc}") from exc
        if center.shape != (n,) or scale.shape != (n,):
            raise ActivityInputError(
                f"FeatureScaler.from_arrays: expected center and scale of shape ({n},), found "
                f"{center.shape} and {scale.shape}")
        if not (np.all(np.isfinite(center)) and np.all(np.isfinite(scale)) and np.all(scale > 0)):
            raise ActivityInputError("FeatureScaler.from_arrays: expected finite centres and positive scales")
        s.center_, s.scale_, s.n_features_ = center, scale, n
        return s

    def __repr__(self) -> str:
        return f"FeatureScaler(method={self.method!r}, columns={self.columns!r})"
