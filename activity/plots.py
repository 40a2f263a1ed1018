"""Figures of the evaluation report (matplotlib, Agg backend, written atomically as PNG).

Each function takes plain numbers (as stored in the experiments' JSON result) and a path, and
returns the path written.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from activity._atomic import atomic_write_bytes  # noqa: E402

_COLORS = plt.get_cmap("tab10").colors


def _save(fig: Any, path: str | Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


def _m(x: Mapping[str, Any] | None) -> float:
    v = None if x is None else x.get("mean")
    return np.nan if v is None else float(v)


def _s(x: Mapping[str, Any] | None) -> float:
    v = None if x is None else x.get("std")
    return 0.0 if v is None else float(v)


def plot_confusion(C: Sequence[Sequence[float]], labels: Sequence[str], title: str, path: str | Path) -> Path:
    """Row-normalised confusion matrix (true class rows, predicted columns), percent."""
    C = np.asarray(C, dtype=float)
    s = C.sum(axis=1, keepdims=True)
    P = np.divide(C, s, out=np.zeros_like(C), where=s > 0) * 100
    n = len(labels)
    fig, ax = plt.subplots(figsize=(0.42 * n + 2.5, 0.42 * n + 2))
    im = ax.imshow(P, cmap="Blues", vmin=0, vmax=100)
    ax.set_xticks(range(n), labels, rotation=90, fontsize=7)
    ax.set_yticks(range(n), labels, fontsize=7)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    for i in range(n):
        for j in range(n):
            if P[i, j] >= 1:
                ax.text(j, i, f"{P[i, j]:.0f}", ha="center", va="center", fontsize=5.5,
                        color="white" if P[i, j] > 60 else "black")
    fig.colorbar(im, ax=ax, fraction=0.046, label="% of true class")
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def plot_per_class(values: Mapping[str, Sequence[float | None]], labels: Sequence[str], title: str,
                   path: str | Path, errors: Mapping[str, Sequence[float | None]] | None = None) -> Path:
    """Grouped bars of per-class accuracy (percent), one colour per model."""
    names = list(values)
    n = len(labels)
    w = 0.8 / max(1, len(names))
    fig, ax = plt.subplots(figsize=(max(6, 0.5 * n + 2), 3.4))
    x = np.arange(n)
    for i, m in enumerate(names):
        v = np.array([np.nan if a is None else a for a in values[m]], float) * 100
        e = None
        if errors and m in errors:
            e = np.array([0 if a is None else a for a in errors[m]], float) * 100
        ax.bar(x + (i - (len(names) - 1) / 2) * w, np.nan_to_num(v), w, yerr=e, label=m,
               color=_COLORS[i % 10], capsize=1.5)
    ax.set_xticks(x, labels, rotation=60, fontsize=7)
    ax.set_ylim(0, 105)
    ax.set_ylabel("accuracy (%)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, ncol=min(6, len(names)))
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def plot_missing(rates: Sequence[float], summary: Mapping[str, Mapping[str, Sequence[Mapping[str, Any]]]],
                 full: Mapping[str, Mapping[str, Mapping[str, Any]]], path: str | Path, test_rate_hz: float) -> Path:
    """Accuracy (mean +- std over random training sets) against the training rate, both levels."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for ax, lvl in zip(axes, ("adl", "ap")):
        for i, m in enumerate(summary):
            mu = np.array([_m(v) for v in summary[m][lvl]]) * 100
            sd = np.array([_s(v) for v in summary[m][lvl]]) * 100
            ax.errorbar(rates, mu, yerr=sd, marker="o", capsize=3, label=m, color=_COLORS[i % 10])
            if m in full:
                ax.axhline(_m(full[m][lvl]) * 100, ls=":", color=_COLORS[i % 10], lw=1)
        ax.set_xscale("log")
        ax.set_xticks(list(rates), [f"{r:g}" for r in rates])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("training rate (Hz)")
        ax.set_title(f"{lvl.upper()} (test at {test_rate_hz:g} Hz; dotted: full training set)", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("accuracy (%)")
    axes[0].legend(fontsize=7)
    return _save(fig, path)


def plot_dropout(fractions: Sequence[float], models: Mapping[str, Mapping[str, Sequence[Mapping[str, Any]]]],
                 path: str | Path) -> Path:
    """Accuracy against the fraction of test frames inside NaN drop-out blocks."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharey=True)
    f = np.asarray(fractions) * 100
    for ax, lvl in zip(axes, ("adl", "ap")):
        for i, m in enumerate(models):
            mu = np.array([_m(v) for v in models[m][lvl]]) * 100
            sd = np.array([_s(v) for v in models[m][lvl]]) * 100
            ax.errorbar(f, mu, yerr=sd, marker="o", capsize=3, label=m, color=_COLORS[i % 10])
        ax.set_xlabel("test frames in drop-out blocks (%)")
        ax.set_title(lvl.upper(), fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("accuracy (%)")
    axes[0].legend(fontsize=7)
    return _save(fig, path)


def plot_level_bars(summary: Mapping[str, Mapping[str, Mapping[str, Any]]], path: str | Path, title: str,
                    key: str = "accuracy") -> Path:
    """Bars of ADL and AP scores (mean +- std) per model (unseen repetitions, online/offline)."""
    names = list(summary)
    fig, ax = plt.subplots(figsize=(max(4.5, 1.2 * len(names) + 2), 3.2))
    x = np.arange(2)
    w = 0.8 / max(1, len(names))
    for i, m in enumerate(names):
        mu = [_m(summary[m][lvl].get(key)) * 100 for lvl in ("adl", "ap")]
        sd = [_s(summary[m][lvl].get(key)) * 100 for lvl in ("adl", "ap")]
        ax.bar(x + (i - (len(names) - 1) / 2) * w, np.nan_to_num(mu), w, yerr=sd, capsize=3,
               label=m, color=_COLORS[i % 10])
    ax.set_xticks(x, ["ADL", "AP"])
    ax.set_ylim(0, 105)
    ax.set_ylabel("accuracy (%)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def plot_online(summary: Mapping[str, Mapping[str, Mapping[str, Any]]], path: str | Path) -> Path:
    """Online (filter) against offline (Viterbi) accuracy per model, both levels."""
    names = list(summary)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharey=True)
    x = np.arange(len(names))
    for ax, lvl in zip(axes, ("adl", "ap")):
        for j, (k, lab) in enumerate((("online", "online (filter)"), ("offline", "offline (Viterbi)"))):
            mu = [_m(summary[m][lvl][k]) * 100 for m in names]
            sd = [_s(summary[m][lvl][k]) * 100 for m in names]
            ax.bar(x + (j - 0.5) * 0.38, np.nan_to_num(mu), 0.38, yerr=sd, capsize=3, label=lab,
                   color=_COLORS[j])
        ax.set_xticks(x, names, fontsize=8)
        ax.set_title(lvl.upper(), fontsize=9)
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("accuracy (%)")
    axes[0].legend(fontsize=7)
    return _save(fig, path)


def plot_evolution(evo: Mapping[str, Any], path: str | Path) -> Path:
    """P(ADL) over time (filtered and smoothed), the true ADL as a band underneath."""
    Pf = np.asarray(evo["filter"], float)
    Ps = np.asarray(evo["smooth"], float)
    true = np.asarray(evo["true_adl"], int)
    adls = list(evo["adls"])
    t = np.arange(Pf.shape[0]) / float(evo.get("fps") or 1.0)
    shown = [k for k in range(len(adls)) if Pf[:, k].max() > 0.05 or Ps[:, k].max() > 0.05 or (true == k).any()]
    fig, axes = plt.subplots(3, 1, figsize=(10, 5.5), sharex=True,
                             gridspec_kw={"height_ratios": [3, 3, 0.6]})
    for ax, P, nm in ((axes[0], Pf, "online: P(ADL | o_1..t)"), (axes[1], Ps, "offline: P(ADL | o_1..T)")):
        for i, k in enumerate(shown):
            ax.plot(t, P[:, k], color=plt.get_cmap("tab20").colors[i % 20], lw=1.2, label=adls[k])
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("probability")
        ax.set_title(nm, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6, ncol=min(6, len(shown)), loc="upper right")
    cmap = {k: plt.get_cmap("tab20").colors[i % 20] for i, k in enumerate(shown)}
    for k in np.unique(true):
        m = true == k
        axes[2].fill_between(t, 0, 1, where=m, color=cmap.get(int(k), "grey"), step="mid")
    axes[2].set_yticks([])
    axes[2].set_ylabel("true", fontsize=8)
    axes[2].set_xlabel("time (s)")
    return _save(fig, path)
