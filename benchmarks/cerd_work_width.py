"""Real tracking at two working resolutions: does the hand fit a visible frame of the CERD clip?

Usage::

    .venv/bin/python benchmarks/cerd_work_width.py [--seeds 0-4] [--widths 320,full] [--clips counter,desk]
        [--frames 4] [--name cerd_work_width]

The shipped real clip ``hoi/data/real/cerd_pour`` (640x360 ZED keyframes 1 s apart, no ground
truth) is tracked exactly as ``tests/test_tracking_real_scenes.py`` tracks it (its small PSO
budget, the first 4 keyframes, frame 0's table) once per tracker seed (``TrackConfig.seed`` and
``HandTrackerConfig.seed``) and working width (``TrackConfig.work_width_px``; ``full`` = None).
A seed "fits a visible frame" when in at least one keyframe where the hand is in view (the test's
annotation, ``HAND_IN_VIEW``) the tracker reports a hand (confidence at or above the lost
threshold) whose palm projects into the test's hand box. Per width: that fraction over the seeds,
and the mean confidence of the visible frames (a continuous measure of the same fits, with more
power than the fraction over a few seeds). The seeds are the tracker's random seeds, not data: the
clip is the same in every run (and the one the test uses, so this is a development measurement).

Writes ``benchmarks/results/<name>.json`` and prints the JSON last.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._results import write_result  # noqa: E402
from tests.test_tracking_real_scenes import HAND_IN_VIEW, _small, cerd_session, palm_pixel  # noqa: E402
from tracking.track import track_session  # noqa: E402


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def _width(text: str) -> int | None:
    return None if text == "full" else int(text)


def run_one(clip: str, width: int | None, seed: int, frames: int) -> dict:
    """Track ``clip`` once; per visible frame its confidence and whether the palm is on the hand."""
    s, _ = cerd_session(clip)
    cfg = _small(max_frames=frames)
    cfg = dataclasses.replace(cfg, work_width_px=width, seed=seed, hand=dataclasses.replace(cfg.hand, seed=seed))
    with tempfile.TemporaryDirectory() as tmp:
        tr = track_session(s, cfg, work_dir=Path(tmp) / "chunks")
    visible, (x0, x1, y0, y1) = HAND_IN_VIEW[clip]
    fitted, conf = [], []
    for i in visible:
        if i >= len(tr):
            continue
        conf.append(float(tr.hand_confidence[i]))
        if np.all(np.isfinite(tr.hand[i])):
            u, v = palm_pixel(s, tr, i)
            fitted.append(bool(x0 <= u <= x1 and y0 <= v <= y1))
        else:
            fitted.append(False)
    return {"seed": seed, "visible_frames": [i for i in visible if i < len(tr)], "confidence": conf,
            "fitted": fitted, "fits_a_visible_frame": bool(any(fitted)), "status": list(tr.status)}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--widths", default="320,full")
    ap.add_argument("--clips", default="counter")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--name", default="cerd_work_width")
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    seeds = _seeds(a.seeds)
    result: dict = {"seeds": seeds, "frames": a.frames, "clips": {}}
    for clip in a.clips.split(","):
        per: dict = {}
        for wt in a.widths.split(","):
            runs = [run_one(clip, _width(wt), sd, a.frames) for sd in seeds]
            conf = [c for r in runs for c in r["confidence"]]
            per[wt] = {"fit_fraction": float(np.mean([r["fits_a_visible_frame"] for r in runs])),
                       "fitted_frames_fraction": float(np.mean([f for r in runs for f in r["fitted"]])),
                       "mean_visible_confidence": float(np.mean(conf)),
                       "runs": runs}
            print(f"{clip} width {wt}: seeds fitting a visible frame {per[wt]['fit_fraction']:.2f}, "
                  f"visible frames fitted {per[wt]['fitted_frames_fraction']:.2f}, "
                  f"mean visible confidence {per[wt]['mean_visible_confidence']:.3f}", flush=True)
        result["clips"][clip] = per
    write_result(a.name, result, a.out, seeds=seeds, command=["benchmarks/cerd_work_width.py", *(argv or sys.argv[1:])])
    summary = {clip: {w: {k: v for k, v in d.items() if k != "runs"} for w, d in per.items()}
               for clip, per in result["clips"].items()}
    print(json.dumps(summary))
    return result


if __name__ == "__main__":
    main()
