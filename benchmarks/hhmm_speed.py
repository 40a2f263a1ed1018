"""Speed of the structured HHMM against hmmlearn, both ways: kernels alone and end to end.

Thesis grammar (11 ADLs, 19 APs): 56 joint (ADL, AP) production states, 26-D full-covariance
Gaussians. The equivalent flat HMM (:meth:`activity.HHMMParams.flatten`) has the same 56
states and a dense 56 x 56 transition matrix. Two comparisons, same data, same process:

``kernels`` (kernel-only ratio)
    One identical ``(T, 56)`` log-emission matrix (the model's own log-likelihoods of sampled
    frames) plus log start/transition probabilities go to hoi's structured kernels
    (:func:`activity.kernels.forward_compact`, :func:`activity.kernels.viterbi_compact`) and to
    hmmlearn's compiled kernels (``hmmlearn._hmmc.forward_log``, ``forward_scaling`` and
    ``viterbi``; ``forward_scaling`` gets ``exp(ll - rowmax)`` computed inside its timing, as
    hmmlearn's ``_score_scaling`` does). The log-likelihoods and the Viterbi paths are checked
    to agree. No emission is evaluated, so the ratio is the gain of the structured recursion
    (``O(sum_k |S_k|^2 + K^2)`` per frame) over the dense one (``O(N^2)``).

``end_to_end`` (what a user sees)
    hoi's :class:`activity.HierarchicalHMM` with its tying (19 Gaussians, one per AP, shared by
    the ADLs that use the AP) against hmmlearn's ``GaussianHMM`` with the same 56 production
    states, which evaluates 56 untied Gaussians (the 19 covariances copied to the states that
    share them). ``filter`` (forward pass: ours ``model.filter``; hmmlearn ``score``),
    ``viterbi`` (``decode``) and ``em_iter`` (one EM iteration: E-step over all frames plus the
    M-step of every parameter). The emission evaluation alone (``emissions``: 19 against 56
    Gaussians) is timed as well, and hmmlearn evaluating only the 19 distinct Gaussians
    (``emissions_19``), so that the emission gain splits into tying (56 -> 19 Gaussians, both
    hmmlearn) and implementation (the same 19), and the end-to-end gain into those and the
    kernel gain.

hmmlearn is run with both of its implementations (``log`` and ``scaling``; the log-space EM
only up to ``--log-em-max-T``); ratios are against the faster one for each operation.
Measurements are interleaved (ours, hmmlearn, ours, ...) and the best of ``--repeat`` runs is
kept (one run from T = 10^5 on), so load drift on a shared machine hits both alike. The result is
written to ``benchmarks/results/hhmm_speed.json`` (with commit, machine, command and seeds) and
the last line printed is JSON. The default sizes (T up to 10^5) take about 2 minutes on a loaded
2-core machine; ``--max-T 1000000`` adds T = 10^6 (several minutes more).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/hhmm_speed.py [--max-T 100000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from hmmlearn import _hmmc  # noqa: E402
from hmmlearn.hmm import GaussianHMM  # noqa: E402

from activity import GaussianNode, Grammar, HHMMParams, HHMMStructure, HierarchicalHMM  # noqa: E402
from activity.kernels import CompactModel, forward_compact, viterbi_compact  # noqa: E402

logger = logging.getLogger("hhmm_speed")
D = 26


def _random_params(st: HHMMStructure, rng: np.random.Generator) -> HHMMParams:
    def dir_rows(mask: np.ndarray) -> np.ndarray:
        out = np.zeros(mask.shape)
        flat = mask.reshape(-1, mask.shape[-1])
        o = out.reshape(-1, mask.shape[-1])
        for r in range(flat.shape[0]):
            idx = np.flatnonzero(flat[r])
            if idx.size:
                o[r, idx] = rng.dirichlet(np.ones(idx.size))
        return out

    ts = dir_rows(st.trans_sub)
    K, M = st.n_adls, st.n_aps
    for k in range(K):  # realistic durations: mostly self-transitions
        for i in range(M):
            if st.trans_sub[k, i, i]:
                ts[k, i] *= 0.1
                ts[k, i, i] += 0.9
    return HHMMParams(dir_rows(st.start_top[None, :])[0], dir_rows(st.trans_top),
                      dir_rows(st.start_sub), ts)


def _best(fns: dict[str, Callable[[], object]], repeat: int) -> dict[str, float]:
    """Best wall time of each function over ``repeat`` interleaved rounds."""
    best = dict.fromkeys(fns, np.inf)
    for _ in range(repeat):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def _scaling_forward(start: np.ndarray, trans: np.ndarray, ll: np.ndarray) -> float:
    """hmmlearn's scaled forward pass on log-likelihoods (row maxima taken out, then added)."""
    mx = ll.max(axis=1, keepdims=True)
    lp, _, _ = _hmmc.forward_scaling(start, trans, np.exp(ll - mx))
    return float(lp + mx.sum())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-T", type=int, default=100_000,
                    help="largest T (sizes 10^3, 10^4, ... up to this)")
    ap.add_argument("--repeat", type=int, default=3, help="best of N runs per measurement")
    ap.add_argument("--seed", type=int, default=0, help="parameter seed (frames: seed + 1)")
    ap.add_argument("--log-em-max-T", type=int, default=10_000,
                    help="run hmmlearn's (slower) log-space EM only up to this T")
    ap.add_argument("--skip-end-to-end", action="store_true", help="kernels only")
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    for name in ("hmmlearn", "activity"):  # "EM did not converge" at n_iter=1, on purpose
        logging.getLogger(name).setLevel(logging.WARNING if name == "activity" else logging.ERROR)

    rng = np.random.default_rng(args.seed)
    g = Grammar.thesis()
    st = HHMMStructure.from_grammar(g)
    K, M = st.n_adls, st.n_aps
    params = _random_params(st, rng)
    means = rng.normal(scale=1.5, size=(M, D))
    A = rng.normal(size=(M, D, D)) / np.sqrt(D)
    covs = A @ np.swapaxes(A, 1, 2) + 0.3 * np.eye(D)
    node = GaussianNode(range(D), "full", "ap")
    node.bind(K, M, st.ap_mask())
    node.set_params(means, covs)
    model = HierarchicalHMM.from_params(params, [node], g)
    cm = CompactModel.build(params)
    states, start, trans, _ = params.flatten()
    if not np.array_equal(states, cm.states):
        raise RuntimeError("flattened and compact state orders differ")
    N = int(states.shape[0])
    aps = states[:, 1]
    counts = {
        "n_adls": K, "n_aps": M, "n_features": D,
        "production_states_hoi": int(cm.n_states), "production_states_hmmlearn": N,
        "gaussians_hoi": int(np.unique(aps).size), "gaussians_hmmlearn": N,
        "transition_entries_hoi": int(cm.blk.size + cm.end.size + cm.pi2.size + cm.A1.size),
        "transition_entries_hmmlearn": int(trans.size),
    }
    logger.info("production states: hoi %d, hmmlearn %d; Gaussians evaluated: hoi %d (tied per "
                "AP), hmmlearn %d", counts["production_states_hoi"],
                counts["production_states_hmmlearn"], counts["gaussians_hoi"],
                counts["gaussians_hmmlearn"])

    def make_ref(impl: str, n_iter: int = 1) -> GaussianHMM:
        ref = GaussianHMM(n_components=N, covariance_type="full", init_params="",
                          params="stmc", n_iter=n_iter, tol=0.0, implementation=impl,
                          min_covar=1e-3)
        ref.startprob_ = start
        ref.transmat_ = trans
        ref.means_ = means[aps]
        ref.covars_ = covs[aps]
        return ref

    def fit_ours(X: np.ndarray) -> None:
        nd = GaussianNode(range(D), "full", "ap")
        nd.bind(K, M, st.ap_mask())
        nd.set_params(means, covs)
        HierarchicalHMM(g, emissions=[nd], n_iter=1, tol=0.0, init_emissions=False).fit(X)

    sizes = [s for s in (1_000, 10_000, 100_000, 1_000_000) if s <= args.max_T]
    if not sizes:
        raise SystemExit(f"--max-T: expected >= 1000, got {args.max_T}")
    Xall, _, _ = model.sample(max(sizes), random_state=args.seed + 1)
    # warm-up (numba JIT, caches) on both sides
    Xw = Xall[:500]
    llw = cm.gather(model.loglik_dense(Xw))
    forward_compact(cm, llw, np.array([0, 500]), False)
    viterbi_compact(cm, llw, np.array([0, 500]), False)
    model.filter(Xw)
    model.viterbi(Xw)
    fit_ours(Xw)
    make_ref("scaling").score(Xw)

    kernels, end_to_end = [], []
    for T in sizes:
        X = Xall[:T]
        rep = args.repeat if T <= 10_000 else 1  # one run from 10^5 on (minutes otherwise)
        # ---- (a) kernels on one identical (T, N) log-emission matrix ----------------------
        ll = np.ascontiguousarray(cm.gather(model.loglik_dense(X)))
        se = np.array([0, T], np.int64)
        t = _best({
            "hoi_forward": lambda ll=ll, se=se: forward_compact(cm, ll, se, False),
            "hmmlearn_forward_log": lambda ll=ll: _hmmc.forward_log(start, trans, ll),
            "hmmlearn_forward_scaling": lambda ll=ll: _scaling_forward(start, trans, ll),
            "hoi_viterbi": lambda ll=ll, se=se: viterbi_compact(cm, ll, se, False),
            "hmmlearn_viterbi": lambda ll=ll: _hmmc.viterbi(start, trans, ll),
        }, rep)
        _, _, ll_hoi, _ = forward_compact(cm, ll, se, False, want_alpha=False)
        ll_log, _ = _hmmc.forward_log(start, trans, ll)
        ll_sc = _scaling_forward(start, trans, ll)
        path_hoi, _, vlp_hoi = viterbi_compact(cm, ll, se, False)
        vlp_ref, path_ref = _hmmc.viterbi(start, trans, ll)
        fwd_ref = min(t["hmmlearn_forward_log"], t["hmmlearn_forward_scaling"])
        krow = {
            "T": T, "seconds": t,
            "loglik_abs_diff_log": abs(float(ll_hoi.sum()) - float(ll_log)),
            "loglik_abs_diff_scaling": abs(float(ll_hoi.sum()) - ll_sc),
            "viterbi_logprob_abs_diff": abs(float(vlp_hoi.sum()) - float(vlp_ref)),
            "viterbi_paths_equal": bool(np.array_equal(path_hoi, path_ref)),
            "speedup": {
                "forward_vs_best": fwd_ref / t["hoi_forward"],
                "forward_vs_log": t["hmmlearn_forward_log"] / t["hoi_forward"],
                "forward_vs_scaling": t["hmmlearn_forward_scaling"] / t["hoi_forward"],
                "viterbi": t["hmmlearn_viterbi"] / t["hoi_viterbi"],
            },
        }
        if not krow["viterbi_paths_equal"] or krow["loglik_abs_diff_log"] > 1e-6 * abs(ll_log):
            logger.warning("T=%d: kernels disagree: %s", T, krow)
        kernels.append(krow)
        logger.info("kernels %s", json.dumps(krow))
        if args.skip_end_to_end:
            continue
        # ---- (b) end to end: hoi with its tying against hmmlearn with the same states ----
        refs = {impl: make_ref(impl) for impl in ("scaling", "log")}
        tied_ref = GaussianHMM(n_components=M, covariance_type="full", init_params="")
        tied_ref.means_, tied_ref.covars_ = means, covs
        em_impls = [i for i in refs if i == "scaling" or T <= args.log_em_max_T]
        ops: dict[str, tuple[Callable[[], object], dict[str, Callable[[], object]]]] = {
            "emissions": (lambda X=X: node.log_likelihood(X),
                          {"any": lambda X=X, r=refs["scaling"]: r._compute_log_likelihood(X)}),
            # hmmlearn evaluating only the 19 distinct Gaussians: splits the emission gain into
            # tying (56 -> 19 Gaussians) and implementation (same 19 Gaussians)
            "emissions_19": (lambda X=X: node.log_likelihood(X),
                             {"any": lambda X=X, r=tied_ref: r._compute_log_likelihood(X)}),
            "filter": (lambda X=X: model.filter(X),
                       {i: (lambda r=r, X=X: r.score(X)) for i, r in refs.items()}),
            "viterbi": (lambda X=X: model.viterbi(X),
                        {"any": lambda X=X, r=refs["scaling"]: r.decode(X)}),
            "em_iter": (lambda X=X: fit_ours(X),
                        {i: (lambda i=i, X=X: make_ref(i).fit(X)) for i in em_impls}),
        }
        ours: dict[str, float] = {}
        theirs: dict[str, dict[str, float]] = {}
        for op, (fn, ref_fns) in ops.items():
            b = _best({"ours": fn, **{f"ref_{i}": f for i, f in ref_fns.items()}}, rep)
            ours[op] = b.pop("ours")
            theirs[op] = {k[4:]: v for k, v in b.items()}
        ll_ours = model.score(X)
        erow = {
            "T": T, "hoi_s": ours, "hmmlearn_s": theirs,
            "loglik_abs_diff": {i: abs(float(r.score(X)) - ll_ours) for i, r in refs.items()},
            "speedup_vs_best_hmmlearn": {op: min(theirs[op].values()) / ours[op] for op in ours},
            # emission gain = tying gain x implementation gain
            "emission_tying_gain": theirs["emissions"]["any"] / theirs["emissions_19"]["any"],
            "emission_implementation_gain": theirs["emissions_19"]["any"] / ours["emissions_19"],
        }
        end_to_end.append(erow)
        logger.info("end_to_end %s", json.dumps(erow))

    summary = {
        "counts": counts,
        "sizes": sizes, "repeat": args.repeat, "log_em_max_T": args.log_em_max_T,
        "omp_threads": os.environ.get("OMP_NUM_THREADS"),
        "kernels": kernels, "end_to_end": end_to_end,
        # compact tables keyed by T, for the README
        "kernel_ratio": {str(r["T"]): {k: round(v, 2) for k, v in r["speedup"].items()}
                         for r in kernels},
        "end_to_end_ratio": {str(r["T"]): {k: round(v, 2) for k, v in
                                           r["speedup_vs_best_hmmlearn"].items()}
                             for r in end_to_end},
        "emission_split": {str(r["T"]): {"tying": round(r["emission_tying_gain"], 2),
                                         "implementation": round(r["emission_implementation_gain"], 2)}
                           for r in end_to_end},
    }
    try:
        from _results import write_result
    except ImportError:  # perception not importable: print only
        pass
    else:
        path = write_result("hhmm_speed", summary, args.out_dir, seeds=[args.seed, args.seed + 1])
        logger.info("wrote %s", path)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
