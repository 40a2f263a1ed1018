"""activity.persist: exact round trips of every fitted model, no refit, typed errors on tampering."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from activity import persist
from activity.baselines import MODEL_NAMES, make_model
from activity.baselines.svm import _SVMStage
from activity.emissions import GaussianNode
from activity.grammar import Grammar
from activity.hhmm import HierarchicalHMM, OnlineFilter
from activity.toy import toy_corpus
from tests.model_helpers import with_test_tcn

SEED = 0
HERE = (__name__,)  # this test module's classes are allowed where a test says so


@pytest.fixture(scope="module")
def corpus():
    train = toy_corpus(n_repetitions=1, activities=["DRINK", "POUR"], seed=SEED)
    test = toy_corpus(n_repetitions=1, activities=["DRINK", "POUR"], seed=SEED + 11)
    X = np.concatenate([s.X for s in test])
    X[5:9] = np.nan  # frames without evidence and
    X[20, :3] = np.nan  # a partly missing frame take the NaN paths of every model
    return train, X, np.array([len(s) for s in test])


@pytest.fixture(scope="module")
def fitted(corpus):
    train, _, _ = corpus
    # torch kinds: the small network of tests/model_helpers.py (storage does not depend on its size)
    return {k: with_test_tcn(make_model(k, Grammar.thesis(), random_state=SEED)).fit_sequences(train)
            for k in MODEL_NAMES}


def _no_fit(monkeypatch, model) -> None:
    """Make every fit the models could call raise, so a load that refits fails."""
    import sklearn.base
    from sklearn.calibration import CalibratedClassifierCV
    from sklearn.pipeline import Pipeline
    from sklearn.svm import SVC

    def boom(*a, **k):
        raise AssertionError("load_model called fit")

    for cls in (type(model), HierarchicalHMM, _SVMStage, SVC, CalibratedClassifierCV, Pipeline,
                sklearn.base.BaseEstimator):
        monkeypatch.setattr(cls, "fit", boom, raising=False)
    monkeypatch.setattr(HierarchicalHMM, "_fit_supervised", boom)


def _same(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        assert x.shape == y.shape
        assert np.array_equal(x, y, equal_nan=True)


def _assert_same_predictions(m, m2, X, lengths) -> None:
    for algo in ("viterbi", "smooth", "filter"):
        _same(m.predict(X, lengths, algorithm=algo), m2.predict(X, lengths, algorithm=algo))
    for algo in ("smooth", "filter"):
        _same(m.predict_proba(X, lengths, algorithm=algo), m2.predict_proba(X, lengths, algorithm=algo))


def _rehash(folder: Path) -> None:
    """Make model.json's member hashes match the (tampered) members again."""
    doc = json.loads((folder / persist.MANIFEST).read_text())
    for name in doc["files"]:
        doc["files"][name] = hashlib.sha256((folder / name).read_bytes()).hexdigest()
    (folder / persist.MANIFEST).write_text(json.dumps(doc))


@pytest.mark.parametrize("kind", MODEL_NAMES)
def test_every_model_kind_round_trips_exactly_without_refit(tmp_path, corpus, fitted, kind, monkeypatch):
    _, X, lengths = corpus
    m = fitted[kind]
    persist.save_model(m, tmp_path / "m.zip")
    persist.save_model(m, tmp_path / "folder")
    _no_fit(monkeypatch, m)
    loaded = [persist.load_model(p) for p in (tmp_path / "m.zip", tmp_path / "folder")]
    # the loaded state is the saved state: saving it again gives the same object tree and arrays
    # (compared before predicting: a prediction may refresh caches keyed on id(), such as
    # GaussianNode._fact_key)
    a = persist._pack(m, ("activity",), ())
    for m2 in loaded:
        b = persist._pack(m2, ("activity",), ())
        assert json.loads(a["model.json"])["root"] == json.loads(b["model.json"])["root"]
        assert a[persist.ARRAYS] == b[persist.ARRAYS]
    for m2 in loaded:
        assert type(m2) is type(m) and m2 is not m
        _assert_same_predictions(m, m2, X, lengths)


def test_zip_is_uncompressed_and_holds_no_pickle(tmp_path, fitted):
    persist.save_model(fitted["hybrid"], tmp_path / "h.zip")
    with zipfile.ZipFile(tmp_path / "h.zip") as z:
        names = z.namelist()
        assert all(i.compress_type == zipfile.ZIP_STORED for i in z.infolist())
        with np.load(io.BytesIO(z.read(persist.ARRAYS)), allow_pickle=False) as npz:
            assert all(npz[k].dtype != object for k in npz.files)
    skops_files = set(names) - {persist.MANIFEST, persist.ARRAYS}
    assert {persist.MANIFEST, persist.ARRAYS} <= set(names)
    assert skops_files == {f"sklearn-{i}.skops" for i in range(len(skops_files))} and skops_files
    assert not any(n.endswith((".pkl", ".pickle", ".joblib")) for n in names)


def test_bare_hhmm_and_an_online_filter_mid_stream(tmp_path, corpus, monkeypatch):
    train, X, lengths = corpus
    Xtr = np.concatenate([s.X[:, :6] for s in train])
    Ltr = [len(s) for s in train]
    hmm = HierarchicalHMM(Grammar.thesis(), emissions=[GaussianNode(tuple(range(6)))],
                          n_iter=3, random_state=np.random.default_rng(SEED))
    hmm.fit(Xtr, Ltr)  # unsupervised EM; random_state is a Generator, stored with its state
    f = OnlineFilter(hmm)
    Xs = np.nan_to_num(X[:, :6], nan=0.0)
    for x in Xs[:10]:
        f.update(x)
    persist.save_model(hmm, tmp_path / "hmm.zip")
    persist.save_model(f, tmp_path / "filter")
    _no_fit(monkeypatch, hmm)
    hmm2 = persist.load_model(tmp_path / "hmm.zip")
    f2 = persist.load_model(tmp_path / "filter")
    X6 = X[:, :6]
    for algo in ("viterbi", "smooth", "filter"):
        _same(hmm.predict(X6, lengths, algorithm=algo), hmm2.predict(X6, lengths, algorithm=algo))
    _same(hmm.predict_proba(X6, lengths), hmm2.predict_proba(X6, lengths))
    assert hmm.score(X6, lengths) == hmm2.score(X6, lengths)
    assert f2.n_frames == 10 and f2.log_likelihood == f.log_likelihood
    for x in Xs[10:30]:  # the restored filter continues the stream exactly
        _same(f.update(x), f2.update(x))
    assert f2.log_likelihood == f.log_likelihood
    # the generator's state came back too
    assert hmm.random_state.random() == hmm2.random_state.random()


# ------------------------------------------------------------------ generic state
@dataclass(frozen=True)
class _Frozen:
    name: str
    weights: tuple[float, ...]


class _Box:
    """A model-like object holding every kind of value the walker knows."""


def _box():
    b = _Box()
    shared = [1, 2]
    b.shared_a, b.shared_b = shared, shared
    b.cycle = b
    b.floats = (0.1, -0.0, float("nan"), float("inf"), -float("inf"), 1e-310)
    b.big = 2**80
    b.np_scalars = (np.float32(0.1), np.int16(-3), np.bool_(True), np.float64(np.pi))
    b.keys = {0.5: "half", (1, "a"): None, frozenset({3}): {2, 3}, True: b"\x00\xff"}
    b.other = (complex(1.5, -2), slice(1, None, 2), range(3, 9, 2), bytearray(b"ab"))
    ro = np.arange(6.0).reshape(2, 3)
    ro.flags.writeable = False
    b.arrays = [ro, np.array([], np.int8), np.array(["ab", "c"]), np.zeros((2, 0, 3), np.complex128),
                np.asfortranarray(np.eye(3))]
    b.same_array = (b.arrays[0], b.arrays[0])
    b.dtype = np.dtype("<u2")
    b.frozen = _Frozen("x", (1.0, 2.0))
    b.cls = _Frozen
    b.rng = np.random.default_rng(7)
    b.legacy_rng = np.random.RandomState(3)
    return b


def test_generic_state_round_trips_with_identity_and_values(tmp_path):
    b = _box()
    persist.save_model(b, tmp_path / "b.zip", allowed_modules=HERE)
    c = persist.load_model(tmp_path / "b.zip", allowed_modules=HERE)
    assert c.cycle is c and c.shared_a is c.shared_b and c.same_array[0] is c.same_array[1]
    assert repr(c.floats) == repr(b.floats) and c.big == b.big
    assert [type(x) for x in c.np_scalars] == [type(x) for x in b.np_scalars]
    assert all(x == y for x, y in zip(c.np_scalars, b.np_scalars))
    assert c.keys == b.keys and c.other == b.other and type(c.other[3]) is bytearray
    for x, y in zip(b.arrays, c.arrays):
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y)
    assert not c.arrays[0].flags.writeable and c.arrays[1].flags.writeable
    assert c.dtype == b.dtype and c.frozen == b.frozen and c.cls is _Frozen
    assert c.rng.random(3).tolist() == b.rng.random(3).tolist()
    assert c.legacy_rng.randint(0, 1000, 5).tolist() == b.legacy_rng.randint(0, 1000, 5).tolist()


def test_a_hybrid_holding_any_sklearn_classifier(tmp_path):
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.linear_model import LogisticRegression

    rng = np.random.default_rng(SEED)
    X, y = rng.normal(size=(80, 4)), rng.integers(0, 3, 80)
    b = _Box()
    b.clfs = [RandomForestClassifier(n_estimators=3, random_state=0).fit(X, y), LogisticRegression().fit(X, y)]
    b.again = b.clfs[1]
    persist.save_model(b, tmp_path / "sk", allowed_modules=HERE)
    c = persist.load_model(tmp_path / "sk", allowed_modules=HERE)
    assert c.again is c.clfs[1]
    for p, q in zip(b.clfs, c.clfs):
        assert np.array_equal(p.predict_proba(X), q.predict_proba(X))


def _torch_net_class():
    """A small conv net following the convention for torch modules (``init_kwargs``)."""
    torch = pytest.importorskip("torch")

    class _TorchNet(torch.nn.Module):
        def __init__(self, n_in: int, hidden: int, causal: bool = True) -> None:
            super().__init__()
            self.init_kwargs = {"n_in": n_in, "hidden": hidden, "causal": causal}
            self.conv = torch.nn.Conv1d(n_in, hidden, 3)
            self.norm = torch.nn.BatchNorm1d(hidden)
            self.out = torch.nn.Linear(hidden, 2)

        def forward(self, x):
            return self.out(self.norm(self.conv(x)).mean(dim=2))

    _TorchNet.__qualname__ = "_TorchNet"  # a module-level name, as a class of activity.* has
    return torch, _TorchNet


def test_torch_module_round_trips_through_safetensors(tmp_path, monkeypatch):
    import sys

    torch, Net = _torch_net_class()
    monkeypatch.setattr(sys.modules[__name__], "_TorchNet", Net, raising=False)
    torch.manual_seed(SEED)
    b = _Box()
    b.net = Net(4, 5)
    b.net.norm.running_mean += 0.5  # a buffer, not a parameter
    b.net.eval()
    b.prior = torch.tensor([0.25, 0.75], dtype=torch.float64)
    b.dtype = torch.float32
    persist.save_model(b, tmp_path / "t.zip", allowed_modules=HERE)
    c = persist.load_model(tmp_path / "t.zip", allowed_modules=HERE)
    x = torch.randn(3, 4, 7)
    with torch.no_grad():
        assert torch.equal(b.net(x), c.net(x))
    assert not c.net.training and c.dtype is torch.float32
    assert torch.equal(c.prior, b.prior) and c.prior.dtype == torch.float64
    del b.net.init_kwargs
    with pytest.raises(persist.UnsupportedValueError, match=r"_Box\.net: .*init_kwargs"):
        persist.save_model(b, tmp_path / "t2.zip", allowed_modules=HERE)


# ------------------------------------------------------------------ save-time errors
@pytest.mark.parametrize("value, what", [
    (lambda x: x, "function"),
    ((i for i in range(3)), "generator"),
    (np.sum, "callable"),
    (Path("/tmp"), "PosixPath"),
    (np.array([object()], dtype=object), "dtype object"),
])
def test_unstorable_values_name_the_attribute(tmp_path, corpus, value, what):
    train, _, _ = corpus
    m = make_model("dbn", Grammar.thesis()).fit_sequences(train)
    m.gauss_.hook = value
    with pytest.raises(persist.UnsupportedValueError, match=rf"LayeredDBN\.gauss_\.hook: .*{what}"):
        persist.save_model(m, tmp_path / "x.zip")
    assert not (tmp_path / "x.zip").exists()


def test_classes_outside_the_allow_list_are_refused_at_save(tmp_path):
    with pytest.raises(persist.UnsupportedValueError, match=r"_Box: .*allow-list"):
        persist.save_model(_Box(), tmp_path / "x.zip")


# ------------------------------------------------------------------ tampered files
@pytest.fixture
def dbn_folder(tmp_path, fitted) -> Path:
    persist.save_model(fitted["dbn"], tmp_path / "dbn")
    return tmp_path / "dbn"


def _edit_manifest(folder: Path, old: str, new: str) -> None:
    text = (folder / persist.MANIFEST).read_text()
    assert old in text
    (folder / persist.MANIFEST).write_text(text.replace(old, new, 1))


@pytest.mark.parametrize("name", ["os:system", "builtins:dict", "subprocess:Popen", "activity.hhmm:np.ndarray",
                                  "activity.hhmm:log", "activity.types:NoSuchClass", "activity.nothere:X"])
def test_unknown_class_name_is_a_typed_error(dbn_folder, name):
    _edit_manifest(dbn_folder, '"activity.baselines.config:FeatureLayout"', json.dumps(name))
    with pytest.raises(persist.UnknownClassError, match="allow-list|not found|not a class"):
        persist.load_model(dbn_folder)


def test_wrong_shape_is_a_typed_error(dbn_folder):
    with np.load(dbn_folder / persist.ARRAYS) as z:
        arrays = {k: z[k] for k in z.files}
    key = max(arrays, key=lambda k: arrays[k].size)
    arrays[key] = arrays[key].ravel()[:-1]
    np.savez(dbn_folder / persist.ARRAYS, **arrays)
    with pytest.raises(persist.ModelFileError, match="content hash mismatch"):
        persist.load_model(dbn_folder)
    _rehash(dbn_folder)  # a consistent but wrong folder
    with pytest.raises(persist.ArrayMismatchError, match=rf"array '{key}': expected dtype .* shape"):
        persist.load_model(dbn_folder)


def test_truncated_files_are_typed_errors(tmp_path, dbn_folder, fitted):
    data = (dbn_folder / persist.ARRAYS).read_bytes()
    (dbn_folder / persist.ARRAYS).write_bytes(data[: len(data) // 2])
    with pytest.raises(persist.ModelFileError, match="content hash mismatch"):
        persist.load_model(dbn_folder)
    _rehash(dbn_folder)
    with pytest.raises(persist.ModelFileError, match="arrays.npz: unreadable"):
        persist.load_model(dbn_folder)
    persist.save_model(fitted["dbn"], tmp_path / "d.zip")
    data = (tmp_path / "d.zip").read_bytes()
    (tmp_path / "d.zip").write_bytes(data[: len(data) // 2])
    with pytest.raises(persist.ModelFileError, match="not a readable activity model zip"):
        persist.load_model(tmp_path / "d.zip")
    (tmp_path / "d.json").write_text("{}")
    with pytest.raises(persist.ModelFileError):
        persist.load_model(tmp_path / "d.json")


def test_schema_and_node_tampering_are_typed_errors(dbn_folder):
    _edit_manifest(dbn_folder, '"schema_version":1', '"schema_version":99')
    with pytest.raises(persist.ModelFileError, match="schema_version 1, found 99"):
        persist.load_model(dbn_folder)
    _edit_manifest(dbn_folder, '"schema_version":99', '"schema_version":1')
    _edit_manifest(dbn_folder, '"$":"tuple"', '"$":"eval"')
    with pytest.raises(persist.ModelFileError, match="unknown node type 'eval'"):
        persist.load_model(dbn_folder)


class _Marker:
    pass


def test_skops_member_with_an_untrusted_type_is_refused(tmp_path, fitted):
    import skops.io as sio
    from sklearn.linear_model import LogisticRegression

    # at save: an sklearn object holding an untrusted type is refused unless trusted explicitly
    clf = LogisticRegression().fit(np.eye(4), [0, 1, 0, 1])
    clf.extra_ = _Marker()
    b = _Box()
    b.clf = clf
    with pytest.raises(persist.UnsupportedValueError, match=r"_Box\.clf: .*trusted list.*_Marker"):
        persist.save_model(b, tmp_path / "b.zip", allowed_modules=HERE)
    trusted = [f"{__name__}._Marker"]
    persist.save_model(b, tmp_path / "b.zip", allowed_modules=HERE, trusted=trusted)
    with pytest.raises(persist.UntrustedTypeError, match="_Marker"):
        persist.load_model(tmp_path / "b.zip", allowed_modules=HERE)
    assert isinstance(persist.load_model(tmp_path / "b.zip", allowed_modules=HERE, trusted=trusted).clf.extra_,
                      _Marker)
    # at load: a swapped-in skops member (hashes made consistent) is checked against the list
    persist.save_model(fitted["svm"], tmp_path / "svm")
    (tmp_path / "svm" / "sklearn-0.skops").write_bytes(sio.dumps(clf))
    _rehash(tmp_path / "svm")
    with pytest.raises(persist.UntrustedTypeError, match="_Marker"):
        persist.load_model(tmp_path / "svm")


class _Cached:
    """Leaves its cache out of the stored state the standard way (``__getstate__``)."""

    def __init__(self) -> None:
        self.weights = np.arange(3.0)
        self._cache_key = id(self.weights)  # process-specific: must not be stored
        self.restored = False

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if not k.startswith("_cache")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, restored=True)


def test_getstate_and_setstate_are_honoured(tmp_path):
    persist.save_model(_Cached(), tmp_path / "c.zip", allowed_modules=HERE)
    with zipfile.ZipFile(tmp_path / "c.zip") as z:
        assert "_cache_key" not in z.read(persist.MANIFEST).decode()
    c = persist.load_model(tmp_path / "c.zip", allowed_modules=HERE)
    assert c.restored and not hasattr(c, "_cache_key") and np.array_equal(c.weights, np.arange(3.0))


def test_dunder_attribute_names_in_a_file_are_refused(dbn_folder):
    _edit_manifest(dbn_folder, '"object_onehot":', '"__class__":')
    with pytest.raises(persist.ModelFileError, match="dunder"):
        persist.load_model(dbn_folder)
