"""``hoi demo``: the whole of hoi on built-in synthetic data, ending in one report.

1. generate a synthetic labelled feature corpus (``hoi.synth`` feature fast path: ground-truth
   motion plus a tracking-noise model);
2. split it by sequence (half of the repetitions for training), train the HHMM and the
   HHMM/SVM hybrid, score both on the held-out sequences (offline Viterbi and online filter);
3. render one new held-out session (a hoi session folder with chessboard views, depth noise and
   ground truth) and process it end to end: calibrate -> track -> features -> infer -> retarget;
4. write ``<out>/report.html`` (+ ``.md``, ``.json``, ``figures/``).

Nothing is faked: a stage whose code is not installed is reported as missing in the output and
in the report, and the stages after it are skipped.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hoi._progress import NullProgress
from hoi.report.document import Figure, Paragraph, Section, table
from hoi.types import ProcessConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoConfig:
    """What the demo generates and how hard it works.

    Parameters
    ----------
    out : str
        Output folder (report, corpus, models, rendered session).
    quick : bool
        Tiny sizes (seconds to a minute; used by the test suite).
    seed : int
        Seed of everything (corpus, split, rendered session).
    activities : tuple of str
        Activity ADLs of the corpus.
    objects_per_activity : int or "all"
        Objects per activity (``hoi.synth`` picks them from the grammar).
    n_repetitions : int
        Repetitions of each (activity, object) in the corpus (half are held out).
    session_activity : (str, str)
        The activity of the rendered held-out session.
    resolution : (int, int)
        Rendered image size (width, height).
    track_budget : (int, int)
        Tracker PSO budget (particles, generations).
    max_session_frames : int or None
        Truncate the rendered session's plan to this many frames (None = whole activity).
    render_calibration : {"intrinsics", "full"}
        What the rendered ``session.json`` holds: the true intrinsics only (the calibrate stage
        then finds the table from the chessboard in the first frame; needs about 320x240 pixels
        for the board to be detected), or intrinsics and table pose (quick mode's tiny images).
    """

    out: str = "hoi-demo"
    quick: bool = False
    seed: int = 0
    activities: tuple[str, ...] = ("POUR", "HNDOVR", "TLUSE", "SPRAY", "DSHWSH", "DRINK", "SHIFT",
                                   "SPRINKLE")
    objects_per_activity: int | str = 1
    n_repetitions: int = 4
    session_activity: tuple[str, str] = ("DRINK", "mug")
    resolution: tuple[int, int] = (320, 240)
    track_budget: tuple[int, int] = (24, 10)
    max_session_frames: int | None = None
    render_calibration: str = "intrinsics"
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if self.n_repetitions < 2:
            raise ValueError(f"DemoConfig.n_repetitions: expected >= 2 (train and test), got {self.n_repetitions}")
        if not self.activities:
            raise ValueError("DemoConfig.activities: expected at least one activity")
        if self.render_calibration not in ("intrinsics", "full"):
            raise ValueError(f"DemoConfig.render_calibration: expected 'intrinsics' or 'full', got {self.render_calibration!r}")

    @classmethod
    def make(cls, *, quick: bool = False, out: str = "hoi-demo", seed: int = 0) -> DemoConfig:
        """The default (a few minutes on 2 cores) or the quick configuration."""
        if quick:
            return cls(out=out, quick=True, seed=seed,
                       activities=("DRINK", "POUR"), n_repetitions=2,
                       session_activity=("DRINK", "mug"), resolution=(160, 120), track_budget=(8, 3),
                       max_session_frames=16, render_calibration="full")
        return cls(out=out, seed=seed)


@dataclass(frozen=True)
class DemoResult:
    """What the demo produced: report paths, headline numbers, missing pieces."""

    out: Path
    report_html: Path
    report_md: Path
    report_json: Path
    headline: dict[str, Any]
    missing: tuple[str, ...]
    failures: tuple[str, ...]
    problems: tuple[str, ...]
    session: str | None
    seconds: float


def _check_activities(grammar: Any, acts: tuple[str, ...]) -> list[str]:
    bad = [a for a in acts if a not in grammar.activity_adls]
    if bad:
        raise ValueError(f"demo: unknown activities {bad}; expected some of {grammar.activity_adls}")
    return list(acts)


def _make_corpus(cfg: DemoConfig, grammar: Any, missing: list[str]) -> tuple[list[Any], str]:
    """The labelled feature corpus: hoi.synth's fast path, or say plainly that it is missing."""
    acts = _check_activities(grammar, cfg.activities)
    try:
        from hoi.synth.fastpath import synth_feature_corpus
    except ImportError as exc:
        missing.append(f"hoi.synth.fastpath.synth_feature_corpus is not available ({exc}): the corpus is "
                       "activity.toy's Gaussian toy corpus instead (not motion-based features)")
        from activity.toy import toy_corpus

        return toy_corpus(grammar, n_repetitions=cfg.n_repetitions, activities=acts, seed=cfg.seed), \
            "activity.toy.toy_corpus (Gaussian toy features; hoi.synth fast path missing)"
    seqs = synth_feature_corpus(grammar, activities=acts, objects_per_activity=cfg.objects_per_activity,
                                repetitions=cfg.n_repetitions, seed=cfg.seed)
    return list(seqs), "hoi.synth feature fast path (planned motion + tracking-noise model)"


def _split(seqs: list[Any], seed: int) -> tuple[list[Any], list[Any]]:
    from activity.splits import assert_disjoint, split_half_repetitions

    sp = split_half_repetitions(seqs, seed=seed)
    train, test = sp.take(seqs)
    assert_disjoint(train, test)
    return train, test


def _evaluate(model: Any, test: list[Any], grammar: Any, problems: list[str]) -> dict[str, Any]:
    """Held-out scores at both levels, offline (Viterbi) and online (filter)."""
    from hoi.report import level_scores as level_report

    out: dict[str, Any] = {}
    t_adl, t_ap, off_adl, off_ap, on_adl, on_ap, lens = [], [], [], [], [], [], []
    for s in test:
        lab = model.infer(s.X, fps=s.fps)
        problems.extend(f"held-out {s.name}: {p}" for p in lab.problems)
        t_adl.append(s.adl)
        t_ap.append(s.ap)
        off_adl.append(lab.adl)
        off_ap.append(lab.ap)
        on_adl.append(lab.adl_online)
        on_ap.append(lab.ap_online)
        lens.append(len(s))
    for lvl, t, off, on, n in (("adl", t_adl, off_adl, on_adl, grammar.n_adls),
                               ("ap", t_ap, off_ap, on_ap, grammar.n_aps)):
        T = np.concatenate(t)
        r_off = level_report(T, np.concatenate(off), n, lens)
        r_on = level_report(T, np.concatenate(on), n, lens)
        out[lvl] = {"offline": {k: v for k, v in r_off.items() if k not in ("confusion", "per_class")},
                    "online": {k: v for k, v in r_on.items() if k not in ("confusion", "per_class")},
                    "confusion": r_off["confusion"]}
    return out


def _session_plan(cfg: DemoConfig, grammar: Any) -> Any:
    from hoi.synth.plan import plan_session

    adl, obj = cfg.session_activity
    plan = plan_session(grammar, [(adl, obj)], np.random.default_rng(cfg.seed + 1000))
    if cfg.max_session_frames is not None and len(plan.timestamps_s) > cfg.max_session_frames:
        # a window around the end of the approach, so the short clip shows the hand meeting
        # the object and several APs (not only the hand entering the scene)
        n = cfg.max_session_frames
        first = next((i for i, a in enumerate(plan.ap) if a != plan.ap[0]), 0)
        a = int(np.clip(first - n // 3, 0, len(plan.ap) - n))
        sl = slice(a, a + n)
        plan = dataclasses.replace(plan, timestamps_s=plan.timestamps_s[sl] - plan.timestamps_s[a],
                                   hand=plan.hand[sl], T_table_object=plan.T_table_object[sl],
                                   ap=plan.ap[sl], adl=plan.adl[sl], grasped=plan.grasped[sl])
    return plan


def _render(cfg: DemoConfig, grammar: Any, dest: Path, missing: list[str]) -> Path | None:
    """Render the held-out session with hoi.synth (None, and a note, when it is missing)."""
    try:
        from hoi.synth import SceneConfig, render_session
    except ImportError as exc:
        missing.append(f"hoi.synth.render_session is not available ({exc}): no session was rendered, "
                       "so calibrate/track/features/infer/retarget could not run on video")
        return None
    from hoi.artifacts import json_sha256
    from hoi.io import atomic_write_json
    from hoi.synth import session_complete

    key = json_sha256({"activity": list(cfg.session_activity), "resolution": list(cfg.resolution),
                       "seed": cfg.seed, "max_frames": cfg.max_session_frames, "quick": cfg.quick,
                       "calibration": cfg.render_calibration})
    marker = dest.parent / f"{dest.name}.render.json"
    if session_complete(dest) and marker.is_file() and json.loads(marker.read_text()).get("key") == key:
        log.info("demo: reusing the rendered session %s", dest)
        return dest
    plan = _session_plan(cfg, grammar)
    scene = SceneConfig(resolution=cfg.resolution, board_pose_views=6 if cfg.quick else 10)
    out = Path(render_session(plan, dest, resolution=cfg.resolution, seed=cfg.seed + 2000, scene=scene,
                              calibration=cfg.render_calibration, overwrite=True))
    atomic_write_json(marker, {"key": key})
    return out


def _frame_figure(session: Path, path: Path) -> Path | None:
    try:
        import matplotlib.pyplot as plt

        from perception.io import open_session

        s = open_session(session)
        f = s[len(s) // 2]
    except Exception as exc:  # noqa: BLE001 - a thumbnail is optional
        log.info("demo: no frame thumbnail (%s)", exc)
        return None
    fig, ax = plt.subplots(1, 2, figsize=(8, 3))
    ax[0].imshow(f.color)
    ax[0].set_title("colour", fontsize=9)
    im = ax[1].imshow(f.depth_m, cmap="viridis")
    ax[1].set_title("depth (m)", fontsize=9)
    fig.colorbar(im, ax=ax[1], fraction=0.046)
    for a in ax:
        a.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def run_demo(cfg: DemoConfig, progress: Any = None) -> DemoResult:
    """Run the demo (see the module docstring) and write the report into ``cfg.out``."""
    from activity.grammar import Grammar
    from hoi import model_store
    from hoi.report import build_report
    from hoi.report import figures as F

    prog = progress or NullProgress()
    t0 = time.perf_counter()
    out = Path(cfg.out).resolve()
    (out / "figures").mkdir(parents=True, exist_ok=True)
    grammar = Grammar.thesis()
    missing: list[str] = []
    failures: list[str] = []
    problems: list[str] = []
    steps = prog.add("demo", total=5)

    # 1. corpus
    prog.advance(steps, 0, "demo: synthetic feature corpus")
    seqs, corpus_source = _make_corpus(cfg, grammar, missing)
    model_store.save_corpus(out / "corpus.npz", seqs, grammar)
    train, test = _split(seqs, cfg.seed)
    prog.advance(steps, 1, "demo: training HHMM and hybrid")

    # 2. models
    models: dict[str, Any] = {}
    scores: dict[str, Any] = {}
    model_dirs: dict[str, Path] = {}
    for kind in ("hhmm", "hybrid"):
        try:
            m = model_store.train_model(kind, train, grammar=grammar, seed=cfg.seed)
        except (ImportError, model_store.ModelFormatError) as exc:
            missing.append(f"model {kind}: cannot be trained in this install ({exc})")
            continue
        model_dirs[kind] = model_store.save_model(m, out / "models" / kind, train)
        models[kind] = m
        try:
            scores[kind] = _evaluate(m, test, grammar, problems)
        except model_store.InferenceError as exc:
            failures.append(f"model {kind}: held-out inference failed: {exc}")
    prog.advance(steps, 1, "demo: rendering a held-out session")

    # 3. render
    session = _render(cfg, grammar, out / "sessions" / "demo_session", missing)
    prog.advance(steps, 1, "demo: processing the session end to end")

    # 4. process
    proc = None
    if session is not None:
        from hoi.pipeline import process_session

        pcfg = ProcessConfig(model=str(model_dirs["hhmm"]) if "hhmm" in model_dirs else None,
                             track_budget=cfg.track_budget)
        proc = process_session(session, pcfg, on_event=prog.on_event, raise_on_error=False)
        for r in proc.stages:
            if r.status == "missing":
                missing.append(f"stage {r.stage} missing: {r.reason}")
            elif r.status == "failed":
                failures.append(f"stage {r.stage} failed: {r.reason}")
        if proc.labels is not None:
            problems.extend(f"session {session.name}: {p}" for p in proc.labels.problems)
    prog.advance(steps, 1, "demo: writing the report")

    # 5. report
    from hoi.pipeline import stage_availability

    for stage, why in stage_availability().items():
        if why != "ok":
            missing.append(f"stage {stage}: code missing in this install: {why}")
    front = []
    rows = []
    bars: dict[str, dict[str, float]] = {}
    for kind, sc in scores.items():
        for lvl in ("adl", "ap"):
            rows.append([kind, lvl.upper(), 100 * sc[lvl]["offline"]["accuracy"],
                         100 * sc[lvl]["online"]["accuracy"], sc[lvl]["offline"]["edit"],
                         sc[lvl]["offline"]["f1@25"]])
            bars.setdefault(f"{kind} {lvl.upper()}", {})["offline"] = 100 * sc[lvl]["offline"]["accuracy"]
            bars[f"{kind} {lvl.upper()}"]["online"] = 100 * sc[lvl]["online"]["accuracy"]
    blocks: list[Any] = [
        Paragraph(f"Corpus: {len(seqs)} labelled sequences ({sum(len(s) for s in seqs)} frames) from "
                  f"{corpus_source}; activities {', '.join(cfg.activities)} "
                  f"({cfg.objects_per_activity} object(s) each), "
                  f"{cfg.n_repetitions} repetitions each, seed {cfg.seed}."),
        Paragraph(f"Split by sequence (never by frame): {len(train)} training and {len(test)} held-out "
                  "sequences (half of the repetitions of every activity). All scores below are on the "
                  "held-out sequences."),
    ]
    if rows:
        blocks.append(table(["model", "level", "offline acc %", "online acc %", "edit", "F1@25"], rows))
        fig = F.bars(bars, out / "figures" / "heldout_accuracy.png", "Held-out frame accuracy")
        blocks.append(Figure("figures/heldout_accuracy.png", "Held-out frame accuracy: offline (Viterbi) "
                             "and online (forward filter), HHMM and HHMM/SVM hybrid"))
        del fig
        for kind, sc in scores.items():
            cf = F.confusion(np.asarray(sc["adl"]["confusion"]), grammar.adls,
                             out / "figures" / f"heldout_confusion_adl_{kind}.png", f"{kind}: held-out ADL confusion")
            blocks.append(Figure(f"figures/{cf.name}", f"{kind}: held-out ADL confusion (offline)"))
    else:
        blocks.append(Paragraph("No model could be trained (see Missing)."))
    front.append(Section("training", "Training on the synthetic corpus", tuple(blocks)))
    sess_blocks: list[Any] = []
    if session is not None:
        adl, obj = cfg.session_activity
        sess_blocks.append(Paragraph(f"Rendered held-out session {session.name}: {adl} with the {obj}, "
                                     f"{cfg.resolution[0]}x{cfg.resolution[1]} pixels, seed {cfg.seed + 1000} "
                                     f"(not in the corpus); tracked with a {cfg.track_budget[0]}x"
                                     f"{cfg.track_budget[1]} PSO budget and inferred with the HHMM."))
        sess_blocks.append(Paragraph(
            "Calibration: session.json holds the true intrinsics only; the calibrate stage located "
            "the table from the chessboard in the first frame." if cfg.render_calibration == "intrinsics"
            else "Calibration: quick mode renders images too small for chessboard detection, so "
                 "session.json holds the true intrinsics and table pose and the calibrate stage "
                 "uses them as they are."))
        thumb = _frame_figure(session, out / "figures" / "session_frame.png")
        if thumb is not None:
            sess_blocks.append(Figure("figures/session_frame.png", "A frame of the rendered session"))
    else:
        sess_blocks.append(Paragraph("No session was rendered (see Missing)."))
    front.append(Section("session", "The held-out session", tuple(sess_blocks)))

    headline: dict[str, Any] = {
        kind: {lvl: {"offline_accuracy": sc[lvl]["offline"]["accuracy"],
                     "online_accuracy": sc[lvl]["online"]["accuracy"]} for lvl in ("adl", "ap")}
        for kind, sc in scores.items()
    }
    rep = build_report([session] if session is not None and proc is not None else [], out,
                       title="hoi demo", front_sections=front,
                       notes=failures + [p for p in problems if p.startswith("held-out")] + missing,
                       extra_data={"demo": {"config": {k: v for k, v in dataclasses.asdict(cfg).items() if k != "extra"},
                                            "corpus_source": corpus_source, "heldout_scores": scores,
                                            "n_train": len(train), "n_test": len(test)}})
    if rep.data.get("overall"):
        headline["session"] = {lvl: {"offline_accuracy": d["accuracy"]} for lvl, d in rep.data["overall"].items()}
    if proc is not None:
        headline["stages"] = {r.stage: r.status for r in proc.stages}
    prog.advance(steps, 1, "demo: done")
    return DemoResult(out=out, report_html=rep.html, report_md=rep.markdown, report_json=rep.json,
                      headline=headline, missing=tuple(dict.fromkeys(missing)),
                      failures=tuple(dict.fromkeys(failures)), problems=tuple(dict.fromkeys(problems)),
                      session=None if session is None else str(session), seconds=time.perf_counter() - t0)
