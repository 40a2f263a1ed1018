"""Why the automatic start's first pose is wrong: observation, search or objective? (issue 13)

Usage::

    python benchmarks/start_objective.py --seed 10334 10346 --data DIR1 DIR2

On rendered sessions of the independent world (``hoi.synth.world``, rendered by
:func:`benchmarks.tracking.render_all`, so a ``--data`` folder is shared with
``benchmarks/tracking.py``), each session's first frame is tracked with the default
``TrackConfig(init="auto")`` (the start on the moving hand, the detection, the automatic
initialisation), and the hand tracker's first automatic initialisation is captured: its
observation and the pose it found. On that same observation the objective that initialisation
searched with (:class:`tracking.objective.HandObjective` under
:func:`tracking.hand_tracker.init_objective_config`, no temporal prior) scores the found pose, the rendered
hand's true parameters (the renderer's own, with the tracker's default hand shape) and the best
pose near the truth: a PSO (64 particles x 40 generations, seeded) started at the true parameters
with the tracker's initial spread. Joint errors are the model's keypoints against the rendered
keypoints (mm, the first frame). Each session is then one of:

- ``right``: the found pose's joints within 50 mm;
- ``observation``: wrong, and the found palm lies 100 mm or more from the true one (the start is
  elsewhere: the detector chose something else) or the best pose near the truth drifts 50 mm or
  more away (the observation does not hold the hand there);
- ``search``: wrong at the hand's place (palm within 100 mm), and the best pose near the truth
  stays within 50 mm and scores better than the found one (the search missed a better basin);
- ``objective``: wrong at the hand's place, the best pose near the truth stays within 50 mm but
  scores no better (the objective prefers the wrong pose).

The peer is the truth itself on the same observation. ``--plot SESSION PNG`` draws that
session's start (the observation, the found pose, the truth). The last line printed is the
results JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

log = logging.getLogger("benchmarks.start_objective")

#: joints within this (mm) of the rendered ones count as right
RIGHT_MM = 50.0
#: a found palm this far (mm) from the true one is a start elsewhere
ELSEWHERE_MM = 100.0
CATEGORIES = ("right", "observation", "search", "objective")


@contextlib.contextmanager
def first_initialisation() -> Iterator[dict]:
    """While active, the first :meth:`HandTracker.auto_initialise` call's observation, result,
    hand shape and configuration are recorded into the yielded dict (the method is restored after)."""
    from tracking.hand_tracker import HandTracker

    cap: dict = {}
    real = HandTracker.auto_initialise

    def wrapped(self, obs, extra_seeds=None, *, palm_table=None):  # noqa: ANN001, ANN202
        step = real(self, obs, extra_seeds, palm_table=palm_table)
        if "obs" not in cap:
            cap.update(obs=obs, x=np.asarray(step.params, float).copy(), shape=self.shape, config=self.config)
        return step

    HandTracker.auto_initialise = wrapped  # type: ignore[method-assign]
    try:
        yield cap
    finally:
        HandTracker.auto_initialise = real  # type: ignore[method-assign]


def classify(joints_found_mm: float, palm_found_mm: float, joints_near_truth_mm: float, e_found: float,
             e_near_truth: float) -> str:
    """One of :data:`CATEGORIES` (see the module docstring)."""
    if joints_found_mm < RIGHT_MM:
        return "right"
    if palm_found_mm >= ELSEWHERE_MM or joints_near_truth_mm >= RIGHT_MM:
        return "observation"
    return "search" if e_near_truth < e_found else "objective"


def session_start(path: Path, seed: int = 0, plot: Path | None = None) -> dict | None:
    """The first automatic initialisation of one session scored as in the module docstring;
    None when the tracker never initialised on the first frame (no hand detected). ``plot``: also
    draw the observation and the poses into that PNG (:func:`plot_start`)."""
    from hoi.synth.render import load_ground_truth
    from perception.io import open_session
    from tracking.hand_model import JOINT_LIMITS, clamp_to_limits, keypoints
    from tracking.hand_tracker import _project, init_objective_config
    from tracking.objective import HandObjective
    from tracking.pso import PSOConfig, pso_minimise
    from tracking.track import TrackConfig, track_session

    s = open_session(path)
    gt = load_ground_truth(path)
    from benchmarks._rendered import tracking_benchmark

    kp_true = tracking_benchmark().true_keypoints(gt)[0]
    with tempfile.TemporaryDirectory() as td, first_initialisation() as cap:
        track_session(s, TrackConfig(init="auto", max_frames=1), work_dir=td, prefetch=False)
    if "obs" not in cap:
        return None
    f = HandObjective(cap["obs"], cap["shape"], init_objective_config(cap["config"]))
    x_true = clamp_to_limits(np.asarray(gt["hand"][0], float))
    near = pso_minimise(f, x_true, cap["config"].spread(1.0), PSOConfig(n_particles=64, n_generations=40),
                        np.random.default_rng(seed), lower=JOINT_LIMITS[:, 0], upper=JOINT_LIMITS[:, 1],
                        project=_project)
    X = np.stack([cap["x"], x_true, near.x])
    e = f(X)
    kp = keypoints(X, cap["shape"])
    joints = np.linalg.norm(kp - kp_true[None], axis=-1).mean(-1) * 1e3
    row = {"joints_found_mm": float(joints[0]), "joints_true_params_mm": float(joints[1]),
           "joints_near_truth_mm": float(joints[2]), "palm_found_mm": float(np.linalg.norm(X[0, :3] - x_true[:3]) * 1e3),
           "e_found": float(e[0]), "e_true_params": float(e[1]), "e_near_truth": float(e[2])}
    row["category"] = classify(row["joints_found_mm"], row["palm_found_mm"], row["joints_near_truth_mm"],
                               row["e_found"], row["e_near_truth"])
    if plot is not None:
        plot_start(plot, cap["obs"], f, X, joints, e, f"{Path(path).name}: {row['category']}",
                   frame=s[0], intrinsics=s.calibration.color if s.calibration else None,
                   keypoints_table=kp[:2])
    return row


def plot_start(out: Path, obs, f, X: np.ndarray, joints_mm: np.ndarray, e: np.ndarray,  # noqa: ANN001
               title: str, *, frame=None, intrinsics=None,  # noqa: ANN001
               keypoints_table: np.ndarray | None = None) -> None:
    """One PNG: the observation the start saw (depth, skin mask, depth foreground of
    :func:`tracking.objective.depth_foreground`) and, for the found pose, the true parameters and
    the best pose near the truth, the rendered silhouette over the skin mask (red: skin only,
    green: rendered only, yellow: both) with its joint error and objective. With ``frame`` (the
    session's first :class:`perception.types.Frame`) and its colour ``intrinsics``: a fourth column
    with the whole colour frame, the observation's region of interest (white box) and
    ``keypoints_table`` (2, 21, 3; table frame, m) of the found pose (green) and the truth (red)
    projected, which shows where the detector looked when the truth lies outside the region."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from perception.atomic import atomic_write
    from tracking.objective import depth_foreground, render_spheres, sphere_centres

    R = render_spheres(sphere_centres(X, f.shape), f.shape.sphere_radii(), obs.intrinsics, obs.T_camera_table)
    fg = depth_foreground(obs, f.config.depth_silhouette_min_gap_m)
    full = frame is not None and intrinsics is not None
    fig, ax = plt.subplots(2, 4 if full else 3, figsize=(14.0 if full else 10.5, 7.8))
    ax[0, 0].imshow(np.where(np.isfinite(obs.depth_m), obs.depth_m, np.nan), cmap="viridis")
    ax[0, 0].set_title("observed depth (white: invalid)")
    ax[0, 1].imshow(obs.skin, cmap="gray")
    ax[0, 1].set_title("skin mask")
    ax[0, 2].imshow(fg & ~obs.skin, cmap="gray")
    ax[0, 2].set_title("off the table, not skin")
    for k, name in enumerate(("found", "true parameters", "best near the truth")):
        rm = R[k] < obs.occluder_m
        img = np.zeros(obs.skin.shape + (3,))
        img[..., 0] = obs.skin
        img[..., 1] = rm
        ax[1, k].imshow(img)
        ax[1, k].set_title(f"{name}\n{joints_mm[k]:.0f} mm off, objective {e[k]:.3f}", fontsize=9)
    if full:
        from perception.geometry import project_points

        ax[0, 3].imshow(frame.color)
        # the region is in working-resolution pixels: the observation's camera is the working
        # camera's ``step``-reduced crop, so the working image is intrinsics.fx / (fx * step) smaller
        k = intrinsics.fx / (obs.intrinsics.fx * obs.step)
        u0, v0, u1, v1 = (k * np.asarray(obs.roi, float)).tolist()
        ax[0, 3].add_patch(plt.Rectangle((u0, v0), u1 - u0, v1 - v0, fill=False, ec="white", lw=1.5))
        ax[0, 3].set_title("first frame: region (white), found (green), truth (red)")
        if keypoints_table is not None:
            T = np.asarray(obs.T_camera_table, float)
            for kp_t, col in zip(keypoints_table, ("lime", "red"), strict=True):
                uv = project_points(kp_t @ T[:3, :3].T + T[:3, 3], intrinsics)
                ax[0, 3].plot(uv[:, 0], uv[:, 1], ".", color=col, ms=3)
        ax[1, 3].axis("off")
    for a in ax.ravel():
        a.set_xticks([])
        a.set_yticks([])
    for a in ax[0]:
        a.title.set_fontsize(9)
    fig.suptitle(title + " (red: skin only, green: rendered only, yellow: both)", fontsize=10)
    fig.tight_layout(h_pad=2.5)
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=80, format="png"))
    plt.close(fig)


def summarise(rows: dict[str, dict | None]) -> dict:
    """Sessions per category, and how often the objective scores the true parameters / the best
    pose near the truth below the found pose."""
    got = [r for r in rows.values() if r is not None]
    return {"sessions": len(rows), "initialised": len(got),
            **{f"sessions_{c}": sum(r["category"] == c for r in got) for c in CATEGORIES},
            "true_params_score_better": sum(r["e_true_params"] < r["e_found"] for r in got),
            "near_truth_scores_better": sum(r["e_near_truth"] < r["e_found"] for r in got),
            "median_e_found": round(float(np.median([r["e_found"] for r in got])), 3) if got else None,
            "median_e_true_params": round(float(np.median([r["e_true_params"] for r in got])), 3) if got else None,
            "median_e_near_truth": round(float(np.median([r["e_near_truth"] for r in got])), 3) if got else None,
            "median_joints_near_truth_mm": round(float(np.median([r["joints_near_truth_mm"] for r in got])), 1)
            if got else None}


def main(argv: list[str] | None = None) -> int:
    from benchmarks._rendered import add_render_args, check_render_args, finish, rendered_sessions

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_render_args(ap)
    ap.add_argument("--plot", nargs=2, action="append", default=[], metavar=("SESSION", "PNG"),
                    help="draw SESSION's start (observation, found pose, truth) into PNG; repeatable")
    args = ap.parse_args(argv)
    check_render_args(ap, args)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    rows: dict[str, dict | None] = {}
    plots = {name: Path(png) for name, png in args.plot}
    for name, path in rendered_sessions(args):
        rows[name] = r = session_start(path, plot=plots.get(name))
        log.warning("%s: %s", name, "not initialised" if r is None else
                    f"{r['category']}: found {r['joints_found_mm']:.0f} mm (objective {r['e_found']:.3f}), "
                    f"near the truth {r['joints_near_truth_mm']:.0f} mm ({r['e_near_truth']:.3f}), "
                    f"true parameters {r['e_true_params']:.3f}")
    pooled = summarise(rows)
    result = {"benchmark": "start_objective", "world": "independent (hoi.synth.world)", "seeds": args.seed,
              "stride": args.stride, "right_mm": RIGHT_MM, "elsewhere_mm": ELSEWHERE_MM,
              "peer": "the rendered hand's true parameters and the best pose near them, on the same observation",
              "pooled": pooled, "per_session": rows}
    return finish("start_objective", result, pooled, args, argv)


if __name__ == "__main__":
    sys.exit(main())
