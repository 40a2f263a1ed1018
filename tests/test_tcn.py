"""The MS-TCN baseline (activity.baselines.tcn): loss, causality, determinism, NaN, learning."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from activity.baselines import make_model  # noqa: E402
from activity.baselines.tcn import (  # noqa: E402
    HybridHHMMTCN,
    TCNConfig,
    TCNFrameClassifier,
    TCNModel,
    build_network,
    network_log_proba,
    smoothing_loss,
    torch_session,
)
from activity.grammar import Grammar  # noqa: E402
from activity.metrics import frame_accuracy  # noqa: E402
from activity.toy import toy_corpus  # noqa: E402
from activity.types import ActivityInputError, NotFittedError  # noqa: E402

TINY = TCNConfig(n_stages=2, n_layers=3, n_channels=8, epochs=3, batch_size=2, dropout=0.2)
#: trains the two networks of a TCNModel on the toy corpus in about 2 s of CPU
SMALL = TCNConfig(n_stages=2, n_layers=4, n_channels=16, epochs=10, batch_size=3, learning_rate=2e-2, dropout=0.0)


def _toy_sequences(n_seq: int = 6, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trivially separable: class c in {0, 1, 2} in runs of 5-15 frames, x0 = c + small noise."""
    rng = np.random.default_rng(seed)
    xs, ys, lengths = [], [], []
    for _ in range(n_seq):
        y = np.concatenate([np.full(rng.integers(5, 16), rng.integers(3)) for _ in range(5)])
        x = np.stack([y + 0.05 * rng.normal(size=y.size), rng.normal(size=y.size)], axis=1)
        xs.append(x)
        ys.append(y)
        lengths.append(y.size)
    return np.concatenate(xs), np.concatenate(ys).astype(np.int64), np.array(lengths)


def _state(net) -> dict[str, np.ndarray]:
    return {k: v.detach().numpy().copy() for k, v in net.state_dict().items()}


def test_import_activity_does_not_import_torch() -> None:
    code = ("import sys, activity, activity.baselines, activity.baselines.tcn, activity.experiments; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_smoothing_loss_matches_a_hand_computation() -> None:
    rng = np.random.default_rng(3)
    logits = rng.normal(0.0, 4.0, (2, 3, 5))  # large: some squared differences exceed tau**2
    mask = np.array([[1, 1, 1, 1, 1], [1, 1, 1, 0, 0]], bool)
    tau = 1.5
    lp = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    total, n = 0.0, 0
    for b in range(2):
        for t in range(1, 5):
            if mask[b, t] and mask[b, t - 1]:
                for c in range(3):
                    total += min((lp[b, c, t] - lp[b, c, t - 1]) ** 2, tau ** 2)
                    n += 1
    assert n == 3 * (4 + 2)
    assert (np.diff(lp, axis=2) ** 2 > tau ** 2).any()  # the truncation is exercised
    L = torch.tensor(logits, requires_grad=True)
    got = smoothing_loss(L, torch.tensor(mask), tau)
    assert float(got.detach()) == pytest.approx(total / n, rel=1e-12)
    got.backward()
    # frame 0 only enters as the (detached) previous frame: no gradient reaches it
    assert np.all(L.grad.numpy()[:, :, 0] == 0.0)
    assert np.abs(L.grad.numpy()[0, :, 1:]).sum() > 0
    # frames past the end of sequence 1 receive no gradient either
    assert np.all(L.grad.numpy()[1, :, 3:] == 0.0)


def test_causal_output_does_not_depend_on_the_future_exactly() -> None:
    with torch_session(0):
        causal = build_network(3, [4, 2], TINY, causal=True)
        acausal = build_network(3, [4, 2], TINY, causal=False)
    rng = np.random.default_rng(1)
    X = rng.normal(size=(60, 3))
    Y = X.copy()
    t = 37
    Y[t + 1:] = rng.normal(size=(60 - t - 1, 3)) * 5
    Y[t + 5, 1] = np.nan
    L = np.array([60])
    for a, b in zip(network_log_proba(causal, X, L), network_log_proba(causal, Y, L)):
        assert np.array_equal(a[:t + 1], b[:t + 1])
        assert not np.array_equal(a[t + 1:], b[t + 1:])
    # the acausal network does look ahead (so the check above can fail)
    a, b = network_log_proba(acausal, X, L)[0], network_log_proba(acausal, Y, L)[0]
    assert not np.array_equal(a[:t + 1], b[:t + 1])


def test_a_padded_batch_gives_the_sequences_one_by_one() -> None:
    with torch_session(2):
        net = build_network(2, [3], TINY, causal=False)
        net.eval()
        rng = np.random.default_rng(2)
        xs = [rng.normal(size=(n, 2)).astype(np.float32) for n in (20, 9)]
        xb = torch.zeros(2, 20, 2)
        mb = torch.zeros(2, 20, dtype=torch.bool)
        for j, x in enumerate(xs):
            xb[j, :len(x)], mb[j, :len(x)] = torch.from_numpy(x), True
        with torch.no_grad():
            batch = net(xb, mb)[-1]
            for j, x in enumerate(xs):
                one = net(torch.from_numpy(x)[None], torch.ones(1, len(x), dtype=torch.bool))[-1][0]
                np.testing.assert_allclose(batch[j, :, :len(x)].numpy(), one.numpy(), rtol=0, atol=1e-5)


def test_two_fits_with_one_seed_are_identical() -> None:
    X, y, L = _toy_sequences()
    a = TCNFrameClassifier(causal=False, config=TINY, random_state=7).fit(X, y, L)
    b = TCNFrameClassifier(causal=False, config=TINY, random_state=7).fit(X, y, L)
    c = TCNFrameClassifier(causal=False, config=TINY, random_state=8).fit(X, y, L)
    sa, sb, sc = _state(a.net_), _state(b.net_), _state(c.net_)
    assert all(np.array_equal(sa[k], sb[k]) for k in sa)
    assert np.array_equal(a.loss_, b.loss_)
    assert np.array_equal(a.predict_proba(X, L), b.predict_proba(X, L))
    assert not all(np.array_equal(sa[k], sc[k]) for k in sa)


def test_torch_global_state_is_left_as_it_was() -> None:
    threads, det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    X, y, L = _toy_sequences(2)
    TCNFrameClassifier(config=TINY).fit(X, y, L)
    assert torch.equal(torch.rand(3), expected)
    assert (torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()) == (threads, det)


def test_classifier_learns_a_separable_toy_set() -> None:
    X, y, L = _toy_sequences(8)
    Xt, yt, Lt = _toy_sequences(4, seed=1)
    cfg = TCNConfig(n_stages=2, n_layers=3, n_channels=8, epochs=15, batch_size=4, learning_rate=2e-2,
                    dropout=0.0)
    for causal in (False, True):
        clf = TCNFrameClassifier(causal=causal, config=cfg, random_state=0).fit(X, y, L)
        assert np.array_equal(clf.classes_, [0, 1, 2])
        assert clf.uses_lengths is True
        assert frame_accuracy(yt, clf.predict(Xt, Lt)) > 0.95
        P = clf.predict_proba(Xt, Lt)
        assert P.shape == (yt.size, 3)
        np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_classifier_classes_are_the_labels_seen_and_minus_one_is_unlabelled() -> None:
    X, y, L = _toy_sequences(3)
    y = np.where(y == 1, 5, y)
    y[:4] = -1
    clf = TCNFrameClassifier(config=TINY).fit(X, y, L)
    assert clf.classes_.tolist() == [0, 2, 5]
    from sklearn.base import clone

    assert clone(clf).get_params() == {"causal": False, "config": TINY, "random_state": 0}
    assert set(clf.predict(X, L)) <= {0, 2, 5}
    with pytest.raises(NotFittedError):
        TCNFrameClassifier().predict_proba(X, L)
    with pytest.raises(ActivityInputError, match="shape"):
        clf.fit(X, y[:-1], L)


def test_nan_frames_are_accepted() -> None:
    X, y, L = _toy_sequences(4)
    X = X.copy()
    X[5:12] = np.nan  # frames without any evidence
    X[20:30, 1] = np.nan  # one column missing
    for causal in (False, True):
        clf = TCNFrameClassifier(causal=causal, config=TINY).fit(X, y, L)
        P = clf.predict_proba(X, L)
        assert np.isfinite(P).all()
        np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    # a feature column that is NaN throughout training is allowed too
    X2 = X.copy()
    X2[:, 1] = np.nan
    assert np.isfinite(TCNFrameClassifier(config=TINY).fit(X2, y, L).predict_proba(X, L)).all()


def _toy_model_data():
    g = Grammar.thesis()
    seqs = toy_corpus(g, n_repetitions=2, activities=g.activity_adls[:2], noise=0.1, separation=2.0, seed=0)
    return g, seqs[::2], seqs[1::2]


def test_tcn_model_follows_the_contract_and_learns_the_toy_corpus() -> None:
    from activity.baselines import stack_sequences

    g, train, test = _toy_model_data()
    m = TCNModel(g, tcn=SMALL, random_state=0).fit_sequences(train)
    X, L, (adl, ap) = stack_sequences(test)
    for alg in ("viterbi", "smooth", "filter"):
        pa, pp = m.predict(X, L, algorithm=alg)
        assert pa.dtype == np.int64 and pa.shape == adl.shape
        assert frame_accuracy(ap, pp) > 0.65, alg  # chance: 1 / 19 APs
        assert frame_accuracy(adl, pa) > 0.75, alg
    Pa, Pp = m.predict_proba(X, L, algorithm="smooth")
    assert Pa.shape == (X.shape[0], g.n_adls) and Pp.shape == (X.shape[0], g.n_aps)
    np.testing.assert_allclose(Pp.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.array_equal(m.predict(X, L, "viterbi")[1], Pp.argmax(axis=1))
    with pytest.raises(ActivityInputError, match="algorithm"):
        m.predict_proba(X, L, algorithm="viterbi")
    with pytest.raises(NotFittedError):
        TCNModel(g).predict(X, L)


def test_networks_rebuild_from_init_kwargs_and_state_dict() -> None:
    import json

    import activity.baselines.tcn as tcn_module

    g, train, test = _toy_model_data()
    m = TCNModel(g, tcn=TINY).fit_sequences(train[:4])
    X = np.concatenate([s.X for s in test])
    for alg, net in (("smooth", m.net_), ("filter", m.net_causal_)):
        cls = getattr(tcn_module, type(net).__name__)
        assert cls is type(net) and type(net).__module__ == "activity.baselines.tcn"
        for mod in net.modules():
            if type(mod).__module__ == "activity.baselines.tcn":
                json.dumps(mod.init_kwargs)
        clone = cls(**json.loads(json.dumps(net.init_kwargs)))
        clone.load_state_dict(net.state_dict())
        before = m.predict_proba(X, None, alg)
        setattr(m, "net_" if alg == "smooth" else "net_causal_", clone)
        assert all(np.array_equal(a, b) for a, b in zip(before, m.predict_proba(X, None, alg)))


def test_registry_builds_the_tcn_kinds_and_the_hybrid_decodes() -> None:
    from activity.baselines import stack_sequences

    assert isinstance(make_model("tcn", Grammar.thesis()), TCNModel)
    assert isinstance(make_model("hybrid_tcn", Grammar.thesis()), HybridHHMMTCN)
    g, train, test = _toy_model_data()
    h = HybridHHMMTCN(g, tcn=SMALL).fit_sequences(train)
    X, L, (adl, ap) = stack_sequences(test)
    for alg in ("viterbi", "filter"):
        pa, pp = h.predict(X, L, algorithm=alg)
        assert frame_accuracy(ap, pp) > 0.65, alg
        assert pa.min() >= 0 and pa.max() < g.n_adls
    Pa, Pp = h.predict_proba(X, L, algorithm="filter")
    np.testing.assert_allclose(Pp.sum(axis=1), 1.0, rtol=0, atol=1e-9)
