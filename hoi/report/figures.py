"""Report figures (matplotlib, Agg backend): timelines, posteriors, confusion, tracking."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hoi.types import InferredLabels  # noqa: E402

_DPI = 90



def plain_text(text: str) -> str:
    """``text`` drawn as written: ``$`` escaped, so a session named ``take$1`` is not mathtext."""
    return str(text).replace("$", r"\$")

def _colors(n: int) -> np.ndarray:
    cmap = plt.get_cmap("tab20")
    return np.array([cmap(i % 20) for i in range(n)])


def _bar(ax: Any, idx: np.ndarray, colors: np.ndarray, y: float, label: str) -> None:
    idx = np.asarray(idx)
    T = len(idx)
    start = 0
    for t in range(1, T + 1):
        if t == T or idx[t] != idx[start]:
            c = (0.85, 0.85, 0.85, 1.0) if idx[start] < 0 else colors[idx[start]]
            ax.barh(y, t - start, left=start, height=0.8, color=c, edgecolor="none")
            start = t
    ax.text(-0.01 * T, y, label, ha="right", va="center", fontsize=8)


def timeline(labels: InferredLabels, true_adl: np.ndarray | None, true_ap: np.ndarray | None,
             path: Path, title: str) -> Path:
    """Stacked ADL and AP bars: truth (if known), offline Viterbi, online filter; the lost spans
    (labels resting on no evidence, ``labels.lost_spans``) hatched."""
    fig, axes = plt.subplots(2, 1, figsize=(11, 3.8), sharex=True)
    for ax, lvl, names, truth, off, on in (
        (axes[0], "ADL", labels.adl_names, true_adl, labels.adl, labels.adl_online),
        (axes[1], "AP", labels.ap_names, true_ap, labels.ap, labels.ap_online),
    ):
        col = _colors(len(names))
        rows = [("online", on), ("offline", off)] + ([("truth", truth)] if truth is not None else [])
        for y, (nm, idx) in enumerate(rows):
            _bar(ax, idx, col, y, nm)
        ax.set_yticks([])
        ax.set_title(f"{lvl}", fontsize=9, loc="left")
        used = sorted(set(np.concatenate([np.asarray(r[1]) for r in rows]).tolist()) - {-1})
        handles = [plt.Rectangle((0, 0), 1, 1, color=col[i]) for i in used]
        texts = [names[i] for i in used]
        for sp in labels.lost_spans:  # labels resting on no evidence: hatched over every row
            ax.axvspan(sp.start, sp.end, facecolor=(0.1, 0.1, 0.1, 0.25), edgecolor="black", hatch="//", lw=0)
        if labels.lost_spans:
            handles.append(plt.Rectangle((0, 0), 1, 1, facecolor=(0.1, 0.1, 0.1, 0.25), hatch="//"))
            texts.append("no evidence")
        ax.legend(handles, texts, fontsize=6, ncol=1 + len(texts) // 7,
                  loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
    axes[1].set_xlabel("frame")
    fig.suptitle(plain_text(title), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def probability_evolution(labels: InferredLabels, path: Path, title: str) -> Path:
    """ADL posteriors over time: smoothed (offline) and filtered (online)."""
    fig, axes = plt.subplots(2, 1, figsize=(10, 3.8), sharex=True)
    col = _colors(len(labels.adl_names))
    for ax, P, nm in ((axes[0], labels.p_adl, "offline (smoothed)"), (axes[1], labels.p_adl_online, "online (filtered)")):
        for k, name in enumerate(labels.adl_names):
            if np.nanmax(P[:, k]) > 0.05:
                ax.plot(P[:, k], color=col[k], lw=1, label=name)
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("P(ADL)", fontsize=8)
        ax.set_title(nm, fontsize=9, loc="left")
    axes[0].legend(fontsize=6, ncol=6, loc="upper right")
    axes[1].set_xlabel("frame")
    fig.suptitle(plain_text(title), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def confusion(C: np.ndarray, names: tuple[str, ...], path: Path, title: str) -> Path:
    """Row-normalised confusion matrix with counts."""
    C = np.asarray(C, dtype=np.float64)
    rows = C.sum(axis=1, keepdims=True)
    N = np.divide(C, rows, out=np.zeros_like(C), where=rows > 0)
    n = len(names)
    fig, ax = plt.subplots(figsize=(0.38 * n + 2.5, 0.38 * n + 2))
    ax.imshow(N, cmap="Blues", vmin=0, vmax=1)
    ax.set_xticks(range(n), names, rotation=90, fontsize=7)
    ax.set_yticks(range(n), names, fontsize=7)
    for i in range(n):
        for j in range(n):
            if C[i, j] > 0:
                ax.text(j, i, f"{N[i, j]:.2f}", ha="center", va="center", fontsize=5,
                        color="white" if N[i, j] > 0.5 else "black")
    ax.set_xlabel("inferred")
    ax.set_ylabel("truth")
    ax.set_title(plain_text(title), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def track_overlay(path: Path, session: Any, track: Any, hand_shape: Any = None, n: int = 6) -> Path:
    """A PNG strip of ``n`` frames: the tracked hand (green) and object (magenta) over the colour
    image, each tile titled with its frame index and status.

    The check a user makes before believing any label. An object of a built-in class is drawn as
    its rendered mesh; an object without a mesh (class ``"unknown"``, a user model) as a magenta
    disc at its tracked position. Frames whose hand or object was not found show nothing there.

    Parameters
    ----------
    path : Path
        PNG to write (atomically).
    session : perception.types.Session
        The session, with a calibration that has ``T_table_camera``.
    track : tracking.types.Track
    hand_shape : tracking.hand_model.HandShape, optional
        The shape given to the tracker (default: the average hand). It is drawn scaled by the
        track's own ``hand_scale`` (the session's hand-size calibration), so the drawn hand is the
        one whose keypoints the track holds.
    n : int
        Frames, evenly spread over the track.
    """
    import cv2

    from perception.atomic import atomic_write_bytes
    from perception.geometry import project_points
    from perception.se3 import invert
    from tracking.hand_model import HandShape, forward_kinematics
    from tracking.objective import render_object_depth, render_spheres
    from tracking.objects import load_object
    from tracking.types import ObjectModelError

    shape = (hand_shape if hand_shape is not None else HandShape.default()).scaled(float(track.hand_scale))
    intr = session.calibration.color
    T_ct = invert(np.asarray(session.calibration.T_table_camera, float))
    try:
        obj = load_object(track.obj_class)
    except ObjectModelError:
        obj = None  # "unknown" or a user model: drawn as a marker
    idx = np.unique(np.linspace(0, len(track) - 1, min(n, len(track))).astype(int))
    tiles = []
    for i in idx:
        img = session[int(i)].color.astype(np.float64)
        if np.all(np.isfinite(track.T_table_object[i])):
            if obj is not None:
                od = render_object_depth(obj, T_ct @ track.T_table_object[i], intr)
                m = np.isfinite(od)
                img[m] = 0.5 * img[m] + 0.5 * np.array([230, 40, 230])
            else:
                p = (T_ct @ track.T_table_object[i][:, 3])[:3]
                if p[2] > 0:
                    u, v = project_points(p[None], intr)[0]
                    cv2.circle(img, (int(round(u)), int(round(v))), max(4, intr.width // 60), (230, 40, 230), -1)
        if np.all(np.isfinite(track.hand[i])):
            c, r = forward_kinematics(track.hand[i][None], shape)
            hd = render_spheres(c, r, intr, T_ct)[0]
            m = np.isfinite(hd)
            img[m] = 0.45 * img[m] + 0.55 * np.array([40, 230, 60])
        tile = np.clip(img, 0, 255).astype(np.uint8)
        scale = max(0.4, intr.width / 800)
        cv2.putText(tile, f"{i}: {track.status[i]}", (4, int(18 * scale) + 2), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    (255, 255, 255), 1 if scale < 0.6 else 2)
        tiles.append(tile)
    strip = np.concatenate(tiles, axis=1)
    if strip.shape[1] > 2400:  # keep the picture a readable size
        k = 2400 / strip.shape[1]
        strip = cv2.resize(strip, (2400, int(round(strip.shape[0] * k))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("could not encode the overlay PNG")
    return atomic_write_bytes(path, buf.tobytes())


def tracking_confidence(track: Any, path: Path, title: str) -> Path:
    """Per-frame hand and object confidence, with lost frames marked."""
    fig, ax = plt.subplots(figsize=(10, 2.2))
    ax.plot(track.hand_confidence, lw=1, label="hand")
    ax.plot(track.object_confidence, lw=1, label="object")
    bad = np.array([s != "ok" for s in track.status])
    if bad.any():
        ax.fill_between(np.arange(len(bad)), 0, 1, where=bad, color="red", alpha=0.15, label="not ok")
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("frame")
    ax.set_ylabel("confidence", fontsize=8)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(plain_text(title), fontsize=9, loc="left")
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def bars(values: dict[str, dict[str, float]], path: Path, title: str, ylabel: str = "accuracy %") -> Path:
    """Grouped bars: ``values[group][series]`` (e.g. model -> level -> accuracy)."""
    groups = list(values)
    series = sorted({s for v in values.values() for s in v})
    x = np.arange(len(groups))
    w = 0.8 / max(len(series), 1)
    fig, ax = plt.subplots(figsize=(1.2 * len(groups) + 3, 2.8))
    for i, s in enumerate(series):
        ys = [values[g].get(s, np.nan) for g in groups]
        ax.bar(x + i * w - 0.4 + w / 2, ys, w, label=plain_text(s))
        for xi, y in zip(x + i * w - 0.4 + w / 2, ys):
            if np.isfinite(y):
                ax.text(xi, y + 1, f"{y:.0f}", ha="center", fontsize=7)
    ax.set_xticks(x, [plain_text(g) for g in groups])
    ax.set_ylim(0, 105)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    ax.set_title(plain_text(title), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path
