"""Online decoding on leave-one-user-out: where lag-0 errors are, and what latency buys (issues 16, 19).

The corpus, rate and folds of ``benchmarks/activity_louo.py --quick`` (6 synthetic users, one
repetition, at most 2 activities per session, 5 Hz, tracker-like noise, 10 % object
misclassification). Each fold fits the HHMM-based kinds of ``--models`` (default ``hhmm``) on
the other users and decodes the held-out user's sessions with every decoder below; the
observation is the model's *causal* one (``hhmm_observation(..., causal=True)``: where a model has a
causal twin, e.g. the causal TCN of ``hybrid_tcn``), except for the offline row.

Decoders and their latency (the decision for frame ``t`` is known at frame ``t + latency``):

- ``offline``: Viterbi on the whole session (not online; the reference).
- ``lag0``: arg-max of the filter ``P(. | O_1..t)`` (latency 0).
- ``hyst<100 tau>``: lag-0 hysteresis on the filter (:func:`activity.fixed_lag.hysteresis_decisions`;
  latency 0).
- ``lag<L>``: fixed-lag smoother, ``P(. | O_1..t+L)`` (latency ``L`` frames, ``L / 5`` s; less for
  the last ``L`` frames of a session, decided at its end).
- ``adapt<L>_<100 tau>``: :class:`activity.fixed_lag.AdaptiveLagDecoder`: each frame's label is
  committed once its posterior reaches ``tau``, at the latest ``L`` frames late (reported: mean,
  90th percentile and maximum latency in seconds).

Diagnosis (``per_seed[*].diagnosis``, and ``--plot``): ADL and AP frame accuracy against the time
since the start of the true ADL segment (0.2 s bins at 5 Hz), per ADL role (approach / activity /
retreat), and where the lag-0 ADL errors go (which ADL the filter chose instead).

``--models oracle_ap`` (not a model: a bound): an HHMM of the same grammar that observes the
*true* AP of every frame (a categorical node, conditioned on the AP) and the observed object
class (the same context node as ``hhmm``), fitted on the training users' labels: a perfect AP
recogniser. Its lag-0 vs offline ADL gap is the part of the online gap that the grammar's
ambiguity alone causes (an activity is not identified before its distinctive APs), whatever the
per-frame perception; it is no bound for a model whose emissions carry activity-specific
evidence beyond the AP (e.g. ``--gaussian-condition adl_ap``).

``--models prefix_bound`` (not a model: a bound without an HHMM): the Bayes decision of a decoder
that knows, at frame ``t``, the session's *true* labels up to ``t`` - the true object, the true
earlier ADL segments, where the current ADL segment began and its APs so far (run-length
collapsed) - and nothing after ``t``. Its lag-0 ADL decision is the ADL most frequent among the
training users' frames with the same context (backing off to less context where the training
users have none); offline it knows the segment's whole AP chain. Counting only, no emissions,
no durations: ``offline - lag0`` of this decoder is the ADL gap that the grammar's shared
prefixes leave to any decoder whose ADL evidence is the APs and the object (its AP rows are the
true APs: 100 %). ``--models prefix_bound_lift``: the same decoder also told, from the first
LIFT frame, whether the segment will TILT or INVRT - the one activity-dependent motion that the
synthetic users make before an activity's distinctive AP (``hoi.synth.plan``: they lift higher
then) - as if that cue were read perfectly: its gap bounds any decoder on these sessions that
does not see the future.

Seeds: reported 101-105 (``activity_louo.REPORTED_SEEDS``); development 1001 (the thresholds and
lags of the grid were chosen on it; every grid point is reported on the reported seeds).

    python benchmarks/online_decoders.py --seeds 1001 --name activity_louo_quick_online_dev --plot P.png
    python benchmarks/online_decoders.py --seeds 101,102,103,104,105

The last line printed is a JSON object.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout's packages

from hoi._threads import apply_thread_limits  # noqa: E402

apply_thread_limits()

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from activity.baselines import make_model  # noqa: E402
from activity.baselines.base import stack_sequences  # noqa: E402
from activity.experiments import ExperimentConfig, add_velocities, feature_layout  # noqa: E402
from activity.fixed_lag import adaptive_lag_decode, fixed_lag_smooth, hysteresis_decisions  # noqa: E402
from activity.grammar import Grammar  # noqa: E402
from activity.metrics import level_report  # noqa: E402
from activity.splits import downsample_corpus, leave_one_user_out  # noqa: E402
from benchmarks._results import write_result  # noqa: E402
from hoi.synth import TrackingNoise, UserCorpusConfig, synth_user_corpus  # noqa: E402

log = logging.getLogger("online_decoders")

REPORTED_SEEDS: tuple[int, ...] = (101, 102, 103, 104, 105)
DEVELOPMENT_SEEDS: tuple[int, ...] = (0, 7, 1001)
RATE_HZ = 5.0
BIN_S = 0.2
N_BINS = 20  # 0 .. 4 s since the segment start
BOUNDS = ("oracle_ap", "prefix_bound", "prefix_bound_lift")  # not models: bounds (module docstring)


def _list(conv):
    return lambda t: tuple(conv(x) for x in t.split(",") if x.strip())


def _since_start(y: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Frames since the start of the current true segment, per frame (restarts at each sequence)."""
    out = np.empty(y.size, np.int64)
    a = 0
    for n in lengths:
        seg = y[a:a + n]
        t0 = 0
        for t in range(n):
            if t and seg[t] != seg[t - 1]:
                t0 = t
            out[a + t] = t - t0
        a += n
    return out


class OracleAP:
    """The ``oracle_ap`` bound (module docstring): an HHMM observing ``[true AP, object class]``.

    Duck-types the one member :func:`fold_scores` reads, ``hhmm_observation``, which returns the
    true APs of the sessions given to :meth:`observe` (the test sessions' own labels: the point
    of an oracle).
    """

    def __init__(self, g: Grammar, layout: Any, config: Any) -> None:
        self.g, self.layout, self.config = g, layout, config
        self._Z: np.ndarray | None = None

    def _obs(self, X: np.ndarray, ap: np.ndarray) -> np.ndarray:
        from activity.baselines.base import object_index

        return np.column_stack([ap.astype(np.float64), object_index(X, self.layout)])

    def fit_sequences(self, train: list) -> OracleAP:
        from activity.emissions import CategoricalNode, ObjectContextNode
        from activity.hhmm import HierarchicalHMM

        X, lengths, (adl, ap) = stack_sequences(train)
        Z = self._obs(X, ap)
        co = np.zeros((self.g.n_adls, max(1, self.layout.n_objects)), bool)
        ok = np.isfinite(Z[:, 1]) & (adl >= 0)
        co[adl[ok], Z[ok, 1].astype(np.int64)] = True
        self.model_ = HierarchicalHMM(self.g, emissions=[CategoricalNode(0, self.g.n_aps, condition="ap"),
                                                         ObjectContextNode(1, co)],
                                      n_iter=1, random_state=0, **self.config.hhmm_priors())
        self.model_.fit(Z, lengths, labels=(adl, ap))
        return self

    def observe(self, test: list) -> None:
        X, _, (_, ap) = stack_sequences(test)
        self._Z = self._obs(X, ap)

    def hhmm_observation(self, X: np.ndarray, lengths: Any, *, causal: bool = False) -> tuple[Any, np.ndarray, np.ndarray]:
        """``(model_, [true AP, object], lengths)`` of the observed sessions (``causal`` changes nothing)."""
        if self._Z is None or self._Z.shape[0] != X.shape[0]:
            raise RuntimeError("OracleAP: call observe(test) with the sessions being decoded first")
        return self.model_, self._Z, np.asarray(lengths)


def _decision_scores(g: Grammar, adl: np.ndarray, ap: np.ndarray, pa: np.ndarray, pp: np.ndarray,
                     l2: np.ndarray, bins: np.ndarray, role: np.ndarray, la: np.ndarray | None,
                     lp: np.ndarray | None, undecided: np.ndarray | None, confusion: bool) -> dict[str, Any]:
    """One decoder's figures: accuracy and edit per level, latencies (``la``/``lp``: frames per
    frame, None offline), correct counts per time bin and role (and on ``undecided`` frames), the
    ADL confusion when ``confusion``."""
    ra, rp = level_report(adl, pa, l2, g.n_adls), level_report(ap, pp, l2, g.n_aps)
    d: dict[str, Any] = {"adl": {m: ra[m] for m in ("accuracy", "edit")},
                         "ap": {m: rp[m] for m in ("accuracy", "edit")}}
    for lvl, lat in (("adl", la), ("ap", lp)):
        if lat is not None:
            d[lvl]["latency_mean_s"] = float(lat.mean() / RATE_HZ)
            d[lvl]["latency_p90_s"] = float(np.percentile(lat, 90) / RATE_HZ)
            d[lvl]["latency_max_s"] = float(lat.max() / RATE_HZ)
    ok_a, ok_p = pa == adl, pp == ap
    d["adl_correct_by_bin"] = np.bincount(bins, ok_a, N_BINS).tolist()
    d["ap_correct_by_bin"] = np.bincount(bins, ok_p, N_BINS).tolist()
    d["adl_correct_by_role"] = np.bincount(role, ok_a, 3).tolist()
    if undecided is not None:
        d["adl_correct_undecided"] = int(np.count_nonzero(ok_a & undecided))
    if confusion:
        d["adl_confusion"] = np.bincount(adl * g.n_adls + pa, minlength=g.n_adls ** 2).reshape(
            g.n_adls, g.n_adls).tolist()
    return d


def _frame_counts(out: dict[str, Any], adl: np.ndarray, bins: np.ndarray, role: np.ndarray,
                  undecided: np.ndarray | None) -> dict[str, Any]:
    """``out`` with the fold's frame counts (per time bin, per role, in all, undecided)."""
    out["_frames_by_bin"] = np.bincount(bins, minlength=N_BINS).tolist()
    out["_frames_by_role"] = np.bincount(role, minlength=3).tolist()
    out["_n_frames"] = int(adl.size)
    if undecided is not None:
        out["_frames_undecided"] = int(np.count_nonzero(undecided))
    return out


def _bins_roles(adl: np.ndarray, l2: np.ndarray, g: Grammar) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: the time bin since the true segment's start and the true ADL's role index."""
    bins = np.minimum(_since_start(adl, l2), N_BINS - 1)
    role = np.array([0 if a in g.approach_adls else 2 if a in g.retreat_adls else 1 for a in g.adls])[adl]
    return bins, role


class PrefixBound:
    """The ``prefix_bound`` decoder (module docstring): counts of the ADL per causal label context.

    A context is ``(object, earlier activity ADLs, the ADL segment just before, the current
    segment's collapsed AP prefix)``; the back-off drops the earlier activities, then the segment
    before, then the object. The lag-0 decision of a test frame is, among the ADLs the grammar
    allows for the context, the one with the most training frames of the most specific context
    the training users have (ties: the lower ADL index); offline the prefix is the segment's
    whole collapsed AP chain. ``first_level`` skips the most specific contexts: the default 2
    (object and prefix; the segment before still restricts what the grammar allows) was the
    best on development seed 1001 (lag-0 ADL 91.7 / 93.6 % without / with the lift cue; 0: 90.5
    / 92.7, 1: 90.9 / 93.1, 3: 89.4 / 92.0): with five training users the earlier activities
    split the counts more than they inform.
    """

    def __init__(self, g: Grammar, *, lift_cue: bool = False, first_level: int = 2) -> None:
        self.g = g
        self.first_level = int(first_level)
        self.lift_cue = bool(lift_cue)
        self.counts_: list[dict[tuple, np.ndarray]] = []
        self.prior_ = np.zeros(g.n_adls)
        self._structure = g.structure()

    def _keys(self, seq: Any, g: Grammar, offline: bool) -> list[tuple[tuple, ...]]:
        """Per frame: the contexts from the most specific to the least (``offline``: whole chains).

        With ``lift_cue`` the object entry is ``(object, clearance)`` from the first LIFT frame on:
        ``clearance`` says whether the segment will TILT or INVRT (the synthetic users lift higher
        then, ``hoi.synth.plan``): the cue as if observed perfectly."""
        adl, ap = np.asarray(seq.adl), np.asarray(seq.ap)
        obj = str(seq.object_class)
        out: list[tuple[tuple, ...]] = []
        earlier: tuple[int, ...] = ()
        before = -1
        t = 0
        while t < adl.size:
            e = t
            while e < adl.size and adl[e] == adl[t]:
                e += 1
            chain: list[int] = []
            for u in range(t, e):
                if not chain or ap[u] != chain[-1]:
                    chain.append(int(ap[u]))
            clear = any(g.aps[a] in ("TILT", "INVRT") for a in chain)
            prefix: list[int] = []
            for u in range(t, e):
                if not prefix or ap[u] != prefix[-1]:
                    prefix.append(int(ap[u]))
                p = tuple(chain if offline else prefix)
                o: Any = obj
                if self.lift_cue and (offline or any(g.aps[a] == "LIFT" for a in prefix)):
                    o = (obj, clear)
                out.append(((o, earlier, before, p), (o, before, p), (o, p), (p,)))
            a = int(adl[t])
            before = a
            if a not in g.approach_adls and a not in g.retreat_adls:
                earlier = earlier + (a,)
            t = e
        return out

    def fit_sequences(self, train: list) -> PrefixBound:
        self.counts_ = [{} for _ in range(2 * 4)]
        for seq in train:
            for off in (False, True):
                for keys, a in zip(self._keys(seq, self.g, off), np.asarray(seq.adl)):
                    if a < 0:
                        continue
                    if not off:
                        self.prior_[a] += 1
                    for level, k in enumerate(keys):
                        c = self.counts_[4 * off + level].setdefault(k, np.zeros(self.g.n_adls))
                        c[a] += 1
        return self

    def _consistent(self, key: tuple, offline: bool) -> np.ndarray:
        """Bool (K,): ADLs the grammar allows for ``(object, _, before, prefix)`` (offline: the whole
        chain, its end included)."""
        obj, _, before, p = key
        clear = None
        if isinstance(obj, tuple):
            obj, clear = obj
        start_top, trans_top, start_sub, trans_sub = self._structure
        ok = np.array([a in self.g.adls_for_object(obj) or a in self.g.approach_adls or a in self.g.retreat_adls
                       for a in self.g.adls])
        if clear is not None:  # activities with a TILT / INVRT step, or without
            ok &= np.array([a in self.g.approach_adls or a in self.g.retreat_adls
                            or bool({"TILT", "INVRT"} & set(self.g.ap_subset(a))) == clear for a in self.g.adls])
        if before >= 0:
            ok &= trans_top[before]
        else:
            ok &= start_top
        if p:
            ok &= start_sub[:, p[0]]
            for a, b in zip(p[:-1], p[1:]):
                ok &= trans_sub[:, a, b]
            if offline:
                ok &= trans_sub[:, p[-1], self.g.n_aps]
        return ok

    def predict(self, seq: Any, *, offline: bool) -> tuple[np.ndarray, np.ndarray]:
        """``(adl, ambiguous)``: per frame the decided ADL and whether several ADLs were possible.

        The ADLs possible are those the grammar allows for the context (object, the segment
        before, the AP prefix; offline the whole chain); among them the one with most training
        frames of the most specific context the training users had, backing off to less context
        (same prefix), then to ever shorter prefixes, then to the training users' ADL frequencies.
        ``ambiguous``: the grammar allows more than one ADL for the context.
        """
        keys = self._keys(seq, self.g, offline)
        pred = np.zeros(len(keys), np.int64)
        amb = np.zeros(len(keys), bool)
        for i, ks in enumerate(keys):
            ok = self._consistent(ks[0], offline)
            if not ok.any():  # labels outside the grammar: decide without it
                ok[:] = True
            f0 = self.first_level
            tables = [(self.counts_[4 + lv], k) for lv, k in enumerate(ks) if lv >= f0] if offline else []
            p = ks[-1][0]
            tables += [(self.counts_[lv], k[:-1] + (p[:n],)) for n in range(len(p), -1, -1)
                       for lv, k in enumerate(ks) if lv >= f0]
            c = self.prior_
            for table, k in tables:
                if k in table and (table[k] * ok).any():
                    c = table[k]
                    break
            c = c * ok
            pred[i] = int(np.argmax(c)) if c.any() else int(np.argmax(ok))
            amb[i] = int(np.count_nonzero(ok)) > 1
        return pred, amb


def prefix_bound_scores(bound: PrefixBound, test: list, g: Grammar,
                        undecided: np.ndarray | None = None) -> dict[str, Any]:
    """:func:`fold_scores`' figures for the ``offline`` and ``lag0`` rows of :class:`PrefixBound`."""
    _, lengths, (adl, ap) = stack_sequences(test)
    l2 = np.asarray(lengths)
    bins, role = _bins_roles(adl, l2, g)
    out: dict[str, Any] = {}
    zero = np.zeros(adl.size)
    for k, off in (("offline", True), ("lag0", False)):
        pr = [bound.predict(s, offline=off) for s in test]
        pa = np.concatenate([p for p, _ in pr])
        amb = np.concatenate([a for _, a in pr])
        # the AP rows are the true APs (the bound's input)
        d = _decision_scores(g, adl, ap, pa, ap, l2, bins, role, None if off else zero, None if off else zero,
                             undecided, confusion=not off)
        d["adl"]["ambiguous_frames"] = float(amb.mean())
        out[k] = d
    return _frame_counts(out, adl, bins, role, undecided)


def fold_scores(model: Any, test: list, g: Grammar, args: argparse.Namespace,
                undecided: np.ndarray | None = None) -> dict[str, Any]:
    """Every decoder's figures on the test sessions (``undecided``: bool per frame, see
    :func:`undecided_frames`; its counts are added when given)."""
    X, lengths, (adl, ap) = stack_sequences(test)
    hm, Z_off, l2 = model.hhmm_observation(X, lengths)
    _, Z, _ = model.hhmm_observation(X, lengths, causal=True)
    preds: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]] = {}
    r = hm.viterbi(Z_off, l2)
    preds["offline"] = (r.adl, r.ap, None, None)
    pa0, pp0 = fixed_lag_smooth(hm, Z, l2, 0)
    preds["lag0"] = (pa0.argmax(1), pp0.argmax(1), np.zeros(adl.size), np.zeros(adl.size))
    for tau in args.hyst:
        preds[f"hyst{round(100 * tau)}"] = (hysteresis_decisions(pa0, l2, tau), hysteresis_decisions(pp0, l2, tau),
                                 np.zeros(adl.size), np.zeros(adl.size))
    ends = np.repeat(np.cumsum(l2), l2) - 1 - np.arange(adl.size)  # frames to the session's last
    for L in args.lags:
        pa, pp = fixed_lag_smooth(hm, Z, l2, L)
        lat = np.minimum(L, ends).astype(float)
        preds[f"lag{L}"] = (pa.argmax(1), pp.argmax(1), lat, lat)
    for L in args.adapt_lags:
        for tau in args.thresholds:
            res = adaptive_lag_decode(hm, Z, l2, max_lag=L, threshold=tau)
            preds[f"adapt{L}_{round(100 * tau)}"] = (res.adl, res.ap, res.adl_latency.astype(float),
                                          res.ap_latency.astype(float))
    bins, role = _bins_roles(adl, l2, g)
    out: dict[str, Any] = {k: _decision_scores(g, adl, ap, pa, pp, l2, bins, role, la, lp, undecided, k == "lag0")
                           for k, (pa, pp, la, lp) in preds.items()}
    return _frame_counts(out, adl, bins, role, undecided)


def undecided_frames(train: list, test: list, g: Grammar) -> np.ndarray:
    """Bool per test frame (stacked): frames whose lag-0 context leaves several ADLs possible.

    The context of ``prefix_bound_lift`` (true object, earlier ADLs, segment start and AP prefix,
    the lift-height cue), fitted on ``train``: a decoder that does not see the future cannot tell
    the ADL of these frames from their context, and the bound itself guesses there.
    """
    b = PrefixBound(g, lift_cue=True).fit_sequences(train)
    return np.concatenate([b.predict(s, offline=False)[1] for s in test])


def run_seed(seed: int, args: argparse.Namespace, g: Grammar) -> dict[str, Any]:
    ccfg = UserCorpusConfig(n_users=6, repetitions=1, max_chain=2, misclassification=0.10,
                            noise=TrackingNoise.tracker_like(0.015))
    seqs = synth_user_corpus(g, seed=seed, config=ccfg)
    ecfg = ExperimentConfig.quick(experiments=("louo",), models=tuple(m for m in args.models if m not in BOUNDS) or ("hhmm",),
                                  seeds=(seed,),
                                  louo_rate_hz=RATE_HZ, reference_max_iter=30)
    if args.gaussian_condition != "ap":  # the HHMM's Gaussians per (ADL, AP) instead of tied across ADLs
        import dataclasses

        b = ecfg.baseline
        ecfg = dataclasses.replace(ecfg, baseline=dataclasses.replace(
            b, ablation=dataclasses.replace(b.ablation, gaussian_condition=args.gaussian_condition)))
    seqs, feats = feature_layout(seqs, ecfg)
    data = add_velocities(downsample_corpus(seqs, RATE_HZ, mode="uniform"), ecfg, feats)
    per_model: dict[str, Any] = {}
    for m in args.models:
        folds = []
        for sp in leave_one_user_out(data):
            t0 = time.perf_counter()
            train, test = sp.take(data)
            und = undecided_frames(train, test, g)
            if m in ("prefix_bound", "prefix_bound_lift"):
                f = prefix_bound_scores(PrefixBound(g, lift_cue=m == "prefix_bound_lift").fit_sequences(train), test, g,
                                        und)
            else:
                if m == "oracle_ap":
                    model: Any = OracleAP(g, feats.layout, ecfg.baseline).fit_sequences(train)
                    model.observe(test)
                else:
                    model = make_model(m, g, ecfg.baseline, layout=feats.layout, random_state=seed)
                    model.fit_sequences(train)
                f = fold_scores(model, test, g, args, und)
            f["user"] = int(test[0].user)
            f["seconds"] = time.perf_counter() - t0
            folds.append(f)
            log.info("seed %d %s user %d: %.0f s", seed, m, f["user"], f["seconds"])
        per_model[m] = {"folds": folds, "summary": _fold_mean(folds)}
    return {"seed": seed, "models": per_model}


def _fold_mean(folds: list[dict[str, Any]]) -> dict[str, Any]:
    """Per decoder: mean over the held-out users of each figure; binned counts summed."""
    out: dict[str, Any] = {}
    for k in (k for k in folds[0] if not k.startswith("_") and isinstance(folds[0][k], dict)):
        d: dict[str, Any] = {}
        for lvl in ("adl", "ap"):
            d[lvl] = {m: float(np.mean([f[k][lvl][m] for f in folds])) for m in folds[0][k][lvl]}
        nb = np.sum([f["_frames_by_bin"] for f in folds], axis=0)
        nr = np.sum([f["_frames_by_role"] for f in folds], axis=0)
        for lvl in ("adl", "ap"):
            c = np.sum([f[k][f"{lvl}_correct_by_bin"] for f in folds], axis=0)
            d[f"{lvl}_accuracy_by_bin"] = (c / np.maximum(nb, 1)).tolist()
        c = np.sum([f[k]["adl_correct_by_role"] for f in folds], axis=0)
        d["adl_accuracy_by_role"] = dict(zip(("approach", "activity", "retreat"), (c / np.maximum(nr, 1)).tolist()))
        if "adl_correct_undecided" in folds[0][k]:
            nu = sum(f["_frames_undecided"] for f in folds)
            nt = sum(f["_n_frames"] for f in folds)
            c = sum(f[k]["adl_correct_undecided"] for f in folds)
            # pooled over the folds' frames: the share of all frames that are undecided and right
            d["adl"]["undecided_frames"] = nu / max(nt, 1)
            d["adl"]["undecided_accuracy"] = c / max(nu, 1)
            d["adl"]["undecided_correct_share"] = c / max(nt, 1)
        if "adl_confusion" in folds[0][k]:
            d["adl_confusion"] = np.sum([f[k]["adl_confusion"] for f in folds], axis=0).tolist()
        out[k] = d
    out["frames_by_bin"] = np.sum([f["_frames_by_bin"] for f in folds], axis=0).tolist()
    return out


def _ms(v: list[float]) -> dict[str, float]:
    a = np.asarray(v, float)
    return {"mean": float(a.mean()), "sd": float(a.std(ddof=1)) if a.size > 1 else 0.0, "n": int(a.size)}


def aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean +- sd over seeds of each decoder's per-seed figures."""
    out: dict[str, Any] = {}
    for m in runs[0]["models"]:
        s0 = runs[0]["models"][m]["summary"]
        out[m] = {k: {lvl: {q: _ms([r["models"][m]["summary"][k][lvl][q] for r in runs]) for q in s0[k][lvl]}
                      for lvl in ("adl", "ap")}
                  for k in s0 if isinstance(s0[k], dict)}
    return out


def plot(run: dict[str, Any], model: str, path: Path, keys: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = run["models"][model]["summary"]
    x = (np.arange(N_BINS) + 0.5) * BIN_S
    n = np.asarray(s["frames_by_bin"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, lvl in zip(axes, ("adl", "ap")):
        for k in keys:
            lab = k if k == "offline" else f"{k} (mean latency {s[k][lvl].get('latency_mean_s', 0):.2f} s)"
            ax.plot(x, 100 * np.asarray(s[k][f"{lvl}_accuracy_by_bin"]), marker=".", label=lab)
        ax.set_xlabel("time since the start of the true ADL segment (s; last bin: >= 3.8 s)")
        ax.set_title(f"{lvl.upper()} frame accuracy, {model}, seed {run['seed']} (LOUO quick, 5 Hz)")
        ax.grid(alpha=0.3)
        ax2 = ax.twinx()
        ax2.bar(x, n, width=BIN_S * 0.8, alpha=0.12, color="k")
        ax2.set_ylabel("frames in bin", color="0.5")
    axes[0].set_ylabel("frame accuracy (%)")
    axes[0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _write(args: argparse.Namespace, runs: list[dict[str, Any]], seconds: float, complete: bool) -> Path:
    done = [r["seed"] for r in runs]
    result = {"seeds": done, "seeds_requested": list(args.seeds), "complete": complete,
              "development_seeds": list(DEVELOPMENT_SEEDS), "rate_hz": RATE_HZ,
              "models": list(args.models), "gaussian_condition": args.gaussian_condition, "lags_frames": list(args.lags), "adapt_lags_frames": list(args.adapt_lags),
              "thresholds": list(args.thresholds), "hysteresis": list(args.hyst), "bin_s": BIN_S,
              "summary": aggregate(runs), "per_seed": runs, "seconds": seconds,
              "plot": str(args.plot) if args.plot else None}
    return write_result(args.name, result, args.out_dir, seeds=done)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=_list(int), default=REPORTED_SEEDS)
    ap.add_argument("--models", type=_list(str), default=("hhmm",), help="HHMM-based kinds (default hhmm), or the bounds oracle_ap (an HHMM on the true APs) "
                         "prefix_bound (counts of the ADL per true label prefix) and prefix_bound_lift "
                         "(the same, told the lift-height cue)")
    ap.add_argument("--lags", type=_list(int), default=(1, 2, 3, 5, 7, 10), help="fixed lags (frames at 5 Hz)")
    ap.add_argument("--adapt-lags", type=_list(int), default=(5, 10), help="adaptive decoder's max lags (frames)")
    ap.add_argument("--thresholds", type=_list(float), default=(0.8, 0.9), help="adaptive decoder's thresholds")
    ap.add_argument("--hyst", type=_list(float), default=(0.6,), help="hysteresis thresholds (lag 0)")
    ap.add_argument("--gaussian-condition", choices=("ap", "adl_ap"), default="ap",
                    help="the HHMM Gaussians: per AP, tied across ADLs (default), or per (ADL, AP) "
                         "(BaselineConfig.ablation.gaussian_condition)")
    ap.add_argument("--name", default="activity_louo_quick_online", help="results file name")
    ap.add_argument("--out-dir", default=None)
    ap.add_argument("--plot", type=Path, default=None, help="PNG of accuracy vs time since segment start (first seed)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    dev = sorted(set(args.seeds) & set(DEVELOPMENT_SEEDS))
    if dev:
        log.warning("seeds %s are development seeds: do not report these figures", dev)
    g = Grammar.thesis()
    t0 = time.perf_counter()
    runs: list[dict[str, Any]] = []
    for s in args.seeds:  # the file is rewritten after every seed: a killed run keeps the seeds done
        runs.append(run_seed(s, args, g))
        path = _write(args, runs, time.perf_counter() - t0, complete=len(runs) == len(args.seeds))
    agg = aggregate(runs)
    if args.plot is not None:
        a = args.adapt_lags[-1]
        keys = ["offline", "lag0", f"hyst{round(100 * args.hyst[0])}", f"lag{5 if 5 in args.lags else args.lags[-1]}",
                f"adapt{a}_{round(100 * args.thresholds[-1])}"]
        plot(runs[0], args.models[0], args.plot, keys)
    total = time.perf_counter() - t0
    for m, d in agg.items():
        print(f"{m}: seeds {list(args.seeds)}  (accuracy ADL / AP %, edit ADL / AP, mean / max latency s)")
        for k, v in d.items():
            lat = (f"{v['adl']['latency_mean_s']['mean']:.2f} / {v['adl']['latency_max_s']['mean']:.1f}"
                   if "latency_mean_s" in v["adl"] else "offline")
            print(f"  {k:14s} {100 * v['adl']['accuracy']['mean']:5.1f} / {100 * v['ap']['accuracy']['mean']:5.1f}"
                  f"   {v['adl']['edit']['mean']:5.1f} / {v['ap']['edit']['mean']:5.1f}   {lat}")
    short = {m: {k: {lvl: round(v[lvl]["accuracy"]["mean"], 4) for lvl in ("adl", "ap")} for k, v in d.items()}
             for m, d in agg.items()}
    print(json.dumps({"benchmark": "online_decoders", "seeds": list(args.seeds), "results_file": str(path),
                      "seconds": round(total, 1), "accuracy": short}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
