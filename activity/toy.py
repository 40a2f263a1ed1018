"""A small, fast generator of labelled feature sequences for tests and quick evaluations.

Not a motion model (that is ``hoi.synth``): every AP has a fixed random mean feature vector,
frames are that mean plus Gaussian noise, and the AP/ADL order is sampled from the grammar. The
layout mimics hoi's 26-D feature vector: 18 continuous columns, the one-hot object block
(one column per grammar object, columns 18-23 for six objects), then 2 continuous columns.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from activity.grammar import Grammar
from activity.types import ActivityInputError, LabelledSequence

#: A small deterministic grammar (8 APs, 4 ADLs: approach, retreat and two activities with one
#: order each) for tests and examples: with noise-free features every model can recover it.
SMALL_GRAMMAR: dict = {
    "schema_version": 1, "name": "small",
    "objects": ["mug", "cup", "bottle", "hammer", "spray_bottle", "salt_sprinkler"],
    "aps": ["A", "R", "G1", "G2", "L", "T", "P", "X"],
    "adls": {
        "APPR": {"role": "approach", "steps": ["A"]},
        "RETR": {"role": "retreat", "steps": ["R"]},
        "ONE": {"objects": ["mug"], "steps": ["G1", "L", "P", "X"]},
        "TWO": {"objects": ["cup"], "steps": ["G2", "L", "T", "P", "X"]},
    },
}


def toy_corpus(
    grammar: Grammar | None = None, *, n_repetitions: int = 4, noise: float = 0.3,
    separation: float = 1.0, segment_frames: tuple[int, int] = (6, 14), fps: float = 30.0,
    activities: Sequence[str] | None = None, seed: int = 0, mean_seed: int = 1234,
    repetition_offset: float = 0.0,
) -> list[LabelledSequence]:
    """One sequence per (activity, allowed object, repetition): approach -> activity -> retreat.

    Parameters
    ----------
    grammar : Grammar, default the thesis grammar.
    n_repetitions : repetitions of every (activity, object) pair.
    noise : standard deviation of the per-frame Gaussian noise (feature units).
    separation : scale of the AP means (standard normal times ``separation``).
    segment_frames : inclusive range of AP segment durations (frames).
    fps : nominal frame rate stored in the sequences.
    activities : subset of activity ADLs (default all).
    seed : seed of durations, orders and noise.
    mean_seed : seed of the AP means (keep it fixed so corpora share one observation model).
    repetition_offset : standard deviation of a per-sequence constant offset (style variation).

    Returns
    -------
    list of LabelledSequence (names ``toy/<activity>/<object>/r<rep>``).
    """
    g = grammar or Grammar.thesis()
    if n_repetitions < 1 or not 1 <= segment_frames[0] <= segment_frames[1]:
        raise ActivityInputError(
            f"toy_corpus: expected n_repetitions >= 1 and 1 <= min <= max segment frames, got "
            f"{n_repetitions}, {segment_frames}"
        )
    acts = list(activities or g.activity_adls)
    for a in acts:
        if a not in g.activity_adls:
            raise ActivityInputError(f"toy_corpus: {a!r} is not an activity ADL of {g.activity_adls}")
    rng = np.random.default_rng(seed)
    means = np.random.default_rng(mean_seed).normal(0.0, separation, (g.n_aps, 20))
    nO = len(g.objects)
    retreat = g.retreat_adls[0]
    out = []
    for a in acts:
        spec = g.spec(a)
        for obj in spec.objects:
            o = g.objects.index(obj)
            for r in range(n_repetitions):
                appr = spec.approaches[int(rng.integers(len(spec.approaches)))]
                adl_l: list[int] = []
                ap_l: list[int] = []
                for adl in (appr, a, retreat):
                    for ap in g.sample_aps(adl, rng):
                        n = int(rng.integers(segment_frames[0], segment_frames[1] + 1))
                        adl_l += [g.adl_index(adl)] * n
                        ap_l += [g.ap_index(ap)] * n
                ap_arr = np.array(ap_l, np.int64)
                T = ap_arr.size
                cont = means[ap_arr] + noise * rng.standard_normal((T, 20))
                cont += repetition_offset * rng.standard_normal(20)
                onehot = np.zeros((T, nO))
                onehot[:, o] = 1.0
                X = np.hstack([cont[:, :18], onehot, cont[:, 18:]])
                out.append(LabelledSequence(
                    X=X, adl=np.array(adl_l, np.int64), ap=ap_arr, activity=a, object_class=obj,
                    repetition=r, user=0, fps=fps, name=f"toy/{a}/{obj}/r{r}",
                ))
    return out
