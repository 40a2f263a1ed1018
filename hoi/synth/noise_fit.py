"""Fit the fast path's tracking-noise model to the errors hoi's tracker makes on rendered sessions.

:class:`hoi.synth.types.TrackingNoise` (used by :func:`hoi.synth.noise.apply_tracking_noise`)
adds to the true state a fast jitter and a slow drift, each Gaussian white noise low-pass
filtered with a Gaussian kernel (:func:`hoi.synth.motion.smooth_noise`), plus runs of lost
frames. Filtered with kernel sigma ``s`` frames, such noise has the autocorrelation
``rho(k) = exp(-k^2 / (4 s^2))``, so the error of one channel has the autocovariance

    C(k) = sigma_j^2 exp(-k^2 / (4 s_j^2)) + sigma_d^2 exp(-k^2 / (4 s_d^2)).

:func:`fit_tracking_noise` measures the tracker's errors on sessions with ground truth (files
written by ``benchmarks/tracking.py`` under ``<out>/tracks/``): palm position (3 axes), palm
orientation (rotation vector of ``R_est R_true^T``), the 20 finger angles, object position and
orientation, on frames where the tracker had an estimate. It fits ``s_j`` and ``s_d`` to the
palm-position autocovariance (least squares over lags 0-45, pooled over sessions and axes),
then each channel group's ``sigma_j^2, sigma_d^2`` by non-negative least squares with those
time constants (the model shares them across channels). Finger and object noise have no drift
term in the model: their sigma is the total standard deviation. Tracking losses: runs of
frames without a hand (object) estimate, their rate per second and the 10-90 % range of their
lengths. Object misclassification: hoi's tracker names one class per session, so the rate is
the frame-weighted fraction of sessions whose class was wrong (``"unknown"`` included), and a
wrong run lasts a whole session.

:func:`load_fitted_noise` reads the shipped fit (``hoi/synth/data/tracking_noise.json``,
versioned) as a :class:`TrackingNoise`; :meth:`TrackingNoise.fitted` is the same.

CLI: ``python -m hoi.synth.noise_fit TRACKS_DIR [--out JSON] [--plot PNG]``.
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hoi.synth.types import SynthInputError, TrackingNoise

log = logging.getLogger(__name__)

__all__ = ["FITTED_NOISE_PATH", "NOISE_SCHEMA_VERSION", "fit_tracking_noise", "load_fitted_noise",
           "model_autocovariance", "read_tracks"]

NOISE_SCHEMA_VERSION = 1
FITTED_NOISE_PATH = Path(__file__).resolve().parent / "data" / "tracking_noise.json"
_MAX_LAG = 45


def _jl(x: np.ndarray) -> list[float | None]:
    """A JSON list (NaN -> null)."""
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(x, float).reshape(-1)]


def model_autocovariance(lags: np.ndarray, sigma_j: float, s_j: float, sigma_d: float, s_d: float) -> np.ndarray:
    """Autocovariance of the jitter + drift model at integer ``lags`` (frames)."""
    k = np.asarray(lags, np.float64)

    def rho(s: float) -> np.ndarray:
        return (k == 0).astype(float) if s <= 1e-6 else np.exp(-k**2 / (4 * s**2))

    return sigma_j**2 * rho(s_j) + sigma_d**2 * rho(s_d)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of the True runs of a boolean array."""
    m = np.r_[False, np.asarray(mask, bool), False]
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _autocov(series: list[np.ndarray], max_lag: int) -> tuple[np.ndarray, np.ndarray]:
    """Pooled autocovariance (lags 0..max_lag) of zero-mean-by-channel series (each (T, C)) and the
    number of products behind each lag; NaN rows split a series."""
    num = np.zeros(max_lag + 1)
    cnt = np.zeros(max_lag + 1)
    for x in series:
        ok = np.all(np.isfinite(x), axis=1)
        for a, b in _runs(ok):
            seg = x[a:b]
            for k in range(min(max_lag + 1, len(seg))):
                p = seg[: len(seg) - k] * seg[k:]
                num[k] += p.sum()
                cnt[k] += p.size
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, num / np.maximum(cnt, 1), np.nan), cnt


def read_tracks(paths: Sequence[str | Path]) -> list[dict[str, Any]]:
    """Load tracker-vs-truth files (``benchmarks/tracking.py`` ``tracks/*.npz``)."""
    out = []
    for p in paths:
        try:
            with np.load(p, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise SynthInputError(f"{p}: cannot read a track file: {exc}") from exc
        for k in ("hand_est", "hand_true", "T_est", "T_true", "obj_class_est", "obj_class", "fps"):
            if k not in d:
                raise SynthInputError(f"{p}: missing {k!r} (expected a benchmarks/tracking.py track file)")
        d["name"] = Path(p).stem
        out.append(d)
    return out


def _frame_rate(d: dict[str, Any]) -> float:
    """Frames per second of a track file: from its timestamps (a strided render has gaps), else ``fps``."""
    t = np.asarray(d.get("timestamps_s", []), float)
    if t.size > 2 and np.all(np.isfinite(t)):
        dt = float(np.median(np.diff(t)))
        if dt > 0:
            return 1.0 / dt
    return float(d["fps"])


def _errors(d: dict[str, Any]) -> dict[str, np.ndarray]:
    from scipy.spatial.transform import Rotation

    he, ht = np.asarray(d["hand_est"], float), np.asarray(d["hand_true"], float)
    n = min(len(he), len(ht))
    he, ht = he[:n], ht[:n]
    ok = np.all(np.isfinite(he), axis=1) & np.all(np.isfinite(ht), axis=1)
    pos = np.full((n, 3), np.nan)
    rot = np.full((n, 3), np.nan)
    fin = np.full((n, 20), np.nan)
    pos[ok] = he[ok, :3] - ht[ok, :3]
    if ok.any():
        Re = Rotation.from_quat(he[ok][:, [4, 5, 6, 3]])
        Rt = Rotation.from_quat(ht[ok][:, [4, 5, 6, 3]])
        rot[ok] = (Re * Rt.inv()).as_rotvec()
    fin[ok] = he[ok, 7:] - ht[ok, 7:]
    Te, Tt = np.asarray(d["T_est"], float)[:n], np.asarray(d["T_true"], float)[:n]
    okp = np.all(np.isfinite(Te.reshape(n, -1)), axis=1) & np.all(np.isfinite(Tt.reshape(n, -1)), axis=1)
    opos = np.full((n, 3), np.nan)
    orot = np.full((n, 3), np.nan)
    opos[okp] = Te[okp, :3, 3] - Tt[okp, :3, 3]
    if okp.any():
        orot[okp] = (Rotation.from_matrix(Te[okp, :3, :3]) * Rotation.from_matrix(Tt[okp, :3, :3]).inv()).as_rotvec()
    return {"pos": pos, "rot": rot, "fin": fin, "opos": opos, "orot": orot, "lost": ~ok, "olost": ~okp}


def _amplitudes(series: list[np.ndarray], s_j: float, s_d: float) -> tuple[float, float, np.ndarray]:
    """``(sigma_j, sigma_d, measured autocovariance)`` by NNLS with fixed time constants."""
    from scipy.optimize import nnls

    c, cnt = _autocov(series, _MAX_LAG)
    lags = np.arange(_MAX_LAG + 1)
    use = cnt > 0
    A = np.stack([model_autocovariance(lags, 1, s_j, 0, 1), model_autocovariance(lags, 0, 1, 1, s_d)], 1)
    w = np.sqrt(cnt / max(cnt.max(), 1))
    if not use.any():
        return 0.0, 0.0, c
    x, _ = nnls(A[use] * w[use, None], c[use] * w[use])
    return float(np.sqrt(x[0])), float(np.sqrt(x[1])), c


def fit_tracking_noise(tracks: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Fit :class:`TrackingNoise` parameters to tracker errors (see the module docstring).

    Parameters
    ----------
    tracks : sequence of dict
        From :func:`read_tracks` (``hand_est``/``hand_true`` (T, 27), ``T_est``/``T_true``
        (T, 4, 4), ``obj_class_est``, ``obj_class``, ``fps``).

    Returns
    -------
    dict
        The versioned JSON document: ``noise`` (TrackingNoise fields), ``misclassification``,
        ``misclassification_run_s``, ``per_finger_sigma_rad`` (5,), ``bias``, ``robust_sigma``,
        ``acf`` (measured and fitted autocovariances) and ``fitted_on``.
    """
    from scipy.optimize import least_squares

    if not tracks:
        raise SynthInputError("fit_tracking_noise: no tracks given")
    E = [_errors(d) for d in tracks]
    fps = float(np.median([_frame_rate(d) for d in tracks]))

    def centred(key: str) -> list[np.ndarray]:
        allx = np.concatenate([e[key] for e in E])
        mu = np.nanmean(allx, axis=0)
        return [e[key] - mu for e in E]

    pos = centred("pos")
    c, cnt = _autocov(pos, _MAX_LAG)
    lags = np.arange(_MAX_LAG + 1)
    use = cnt > 0
    if not np.isfinite(c[0]) or c[0] <= 0:
        raise SynthInputError("fit_tracking_noise: no tracked hand frames to fit")
    w = np.sqrt(cnt / cnt.max())

    def resid(x: np.ndarray) -> np.ndarray:
        sj, sd, f = x
        m = model_autocovariance(lags, np.sqrt(f * c[0]), sj, np.sqrt((1 - f) * c[0]), sd)
        return ((m - c) / c[0] * w)[use]

    c = np.nan_to_num(c)

    sol = least_squares(resid, x0=[1.5, 20.0, 0.5], bounds=([0.0, 0.5, 0.0], [15.0, 400.0, 1.0]))
    s_j, s_d = float(sol.x[0]), float(max(sol.x[1], sol.x[0]))
    pj, pd, c_pos = _amplitudes(pos, s_j, s_d)
    rj, rd, c_rot = _amplitudes(centred("rot"), s_j, s_d)
    fin = np.concatenate([e["fin"] for e in E])
    fin_sd = np.nanstd(fin, axis=0)
    per_finger = [float(np.sqrt(np.nanmean(fin_sd[4 * k:4 * k + 4] ** 2))) for k in range(5)]
    opos = np.concatenate([e["opos"] for e in E])
    orot = np.concatenate([e["orot"] for e in E])

    def loss_stats(key: str) -> tuple[float, tuple[int, int]]:
        runs = [b - a for e in E for a, b in _runs(e[key])]
        total_s = sum(len(e[key]) for e in E) / fps
        if not runs:
            return 0.0, (1, 1)
        lo, hi = np.percentile(runs, [10, 90])
        return len(runs) / total_s, (max(1, int(round(lo))), max(1, int(round(hi))))

    hrate, hlen = loss_stats("lost")
    orate, olen = loss_stats("olost")
    frames = np.array([len(d["hand_true"]) for d in tracks], float)
    wrong = np.array([str(d["obj_class_est"]) != str(d["obj_class"]) for d in tracks])
    mis = float(np.sum(frames * wrong) / frames.sum())

    def sd3(x: np.ndarray) -> float:  # per-axis standard deviation, pooled
        return float(np.sqrt(np.nanmean(np.nanvar(x, axis=0))))

    noise = TrackingNoise(
        hand_pos_sigma_m=pj, hand_rot_sigma_deg=float(np.degrees(rj)), finger_sigma_rad=float(np.sqrt(np.mean(fin_sd**2))),
        obj_pos_sigma_m=sd3(opos), obj_rot_sigma_deg=float(np.degrees(sd3(orot))), jitter_time_s=s_j / fps,
        drift_sigma_m=pd, drift_rot_deg=float(np.degrees(rd)), drift_time_s=s_d / fps,
        hand_dropout_per_s=hrate, obj_dropout_per_s=orate, dropout_frames=(min(hlen[0], olen[0]), max(hlen[1], olen[1])))
    allpos = np.concatenate([e["pos"] for e in E])
    mad = np.nanmedian(np.abs(allpos - np.nanmedian(allpos, 0)), 0) * 1.4826
    fitted_pos = model_autocovariance(lags, pj, s_j, pd, s_d)
    return {
        "schema_version": NOISE_SCHEMA_VERSION, "kind": "hoi-tracking-noise",
        "noise": {k: (list(v) if isinstance(v, tuple) else v) for k, v in noise.__dict__.items()},
        "misclassification": mis, "misclassification_run_s": float(np.mean(frames) / fps),
        "per_finger_sigma_rad": per_finger,
        "bias": {"hand_pos_m": _jl(np.nanmean(allpos, 0)), "obj_pos_m": _jl(np.nanmean(opos, 0))},
        "robust_sigma": {"hand_pos_mad_m": _jl(mad)},
        "acf": {"lags": lags.tolist(), "hand_pos_measured": _jl(c_pos), "hand_pos_fitted": _jl(fitted_pos),
                "hand_rot_measured": _jl(c_rot), "hand_rot_fitted": _jl(model_autocovariance(lags, rj, s_j, rd, s_d))},
        "fitted_on": {"tracks": [d["name"] for d in tracks], "frames": int(frames.sum()), "fps": fps,
                      "tracked_hand_frames": int(sum((~e["lost"]).sum() for e in E)),
                      "sessions_misclassified": int(wrong.sum())},
    }


def load_fitted_noise(path: str | Path | None = None) -> tuple[TrackingNoise, dict[str, Any]]:
    """The fitted :class:`TrackingNoise` and its full document (default: the shipped fit)."""
    p = Path(path) if path is not None else FITTED_NOISE_PATH
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SynthInputError(f"{p}: cannot read a tracking-noise fit: {exc}") from exc
    if doc.get("kind") != "hoi-tracking-noise" or doc.get("schema_version") != NOISE_SCHEMA_VERSION:
        raise SynthInputError(f"{p}: expected a hoi-tracking-noise document of schema {NOISE_SCHEMA_VERSION}, "
                              f"got kind {doc.get('kind')!r}, schema {doc.get('schema_version')!r}")
    kw = dict(doc["noise"])
    kw["dropout_frames"] = tuple(int(x) for x in kw["dropout_frames"])
    return TrackingNoise(**kw), doc


def plot_fit(tracks: Sequence[dict[str, Any]], doc: dict[str, Any], path: str | Path) -> Path:
    """Measured vs fitted: palm-position error histogram and autocovariance, finger and object errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    E = [_errors(d) for d in tracks]
    nz = doc["noise"]
    fig, ax = plt.subplots(1, 4, figsize=(15, 3.4))
    pos = np.concatenate([e["pos"] for e in E]).reshape(-1) * 1e3
    pos = pos[np.isfinite(pos)]
    sig = np.hypot(nz["hand_pos_sigma_m"], nz["drift_sigma_m"]) * 1e3
    ax[0].hist(pos - np.mean(pos), bins=60, density=True, alpha=0.6, label="tracker (measured)")
    xs = np.linspace(-4 * sig, 4 * sig, 200)
    ax[0].plot(xs, np.exp(-xs**2 / (2 * sig**2)) / (sig * np.sqrt(2 * np.pi)), "k-", label=f"fitted N(0, {sig:.0f} mm)")
    ax[0].set_xlabel("palm position error per axis (mm)")
    ax[0].legend(fontsize=7)
    a = doc["acf"]
    lags = np.asarray(a["lags"]) / doc["fitted_on"]["fps"]
    ax[1].plot(lags, np.asarray(a["hand_pos_measured"], dtype=float) * 1e6, "o", ms=3, label="measured")
    ax[1].plot(lags, np.asarray(a["hand_pos_fitted"]) * 1e6, "k-", label="jitter + drift fit")
    ax[1].set_xlabel("lag (s)")
    ax[1].set_ylabel("palm position autocovariance (mm$^2$)")
    ax[1].legend(fontsize=7)
    fin = np.concatenate([e["fin"] for e in E]).reshape(-1)
    fin = fin[np.isfinite(fin)]
    s = nz["finger_sigma_rad"]
    ax[2].hist(fin - np.mean(fin), bins=60, density=True, alpha=0.6)
    xs = np.linspace(-4 * s, 4 * s, 200)
    ax[2].plot(xs, np.exp(-xs**2 / (2 * s**2)) / (s * np.sqrt(2 * np.pi)), "k-")
    ax[2].set_xlabel("finger angle error (rad)")
    op = np.concatenate([e["opos"] for e in E]).reshape(-1) * 1e3
    op = op[np.isfinite(op)]
    s = nz["obj_pos_sigma_m"] * 1e3
    ax[3].hist(op - np.mean(op), bins=60, density=True, alpha=0.6)
    xs = np.linspace(-4 * s, 4 * s, 200)
    ax[3].plot(xs, np.exp(-xs**2 / (2 * s**2)) / (s * np.sqrt(2 * np.pi)), "k-")
    ax[3].set_xlabel("object position error per axis (mm)")
    fig.suptitle(f"tracking-noise fit: {doc['fitted_on']['frames']} frames, {len(tracks)} tracked sessions", fontsize=9)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="fit the fast path's tracking-noise model to tracker errors")
    ap.add_argument("tracks", help="folder of benchmarks/tracking.py track files (<out>/tracks)")
    ap.add_argument("--pattern", default="*_independent_*.npz")
    ap.add_argument("--out", default=str(FITTED_NOISE_PATH))
    ap.add_argument("--plot", default=None)
    ap.add_argument("--note", default="", help="provenance text stored in the JSON (seed, command)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    files = sorted(Path(args.tracks).glob(args.pattern))
    tracks = read_tracks(files)
    doc = fit_tracking_noise(tracks)
    doc["fitted_on"]["note"] = args.note
    from perception.atomic import atomic_write_json

    atomic_write_json(Path(args.out), doc)
    if args.plot:
        plot_fit(tracks, doc, args.plot)
    print(json.dumps({"out": args.out, "noise": doc["noise"], "misclassification": doc["misclassification"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
