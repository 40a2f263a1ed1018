"""Any two-level hierarchy (issue 16): user grammars without roles, top levels, label checks."""

from __future__ import annotations

import hashlib
import itertools
import json
from importlib import resources

import numpy as np
import pytest
import yaml

from activity import GaussianNode, HierarchicalHMM
from activity.baselines import (
    FlatHMM,
    HHMMClassifier,
    HybridHHMMSVM,
    LayeredDBN,
    TwoStageSVM,
    make_model,
)
from activity.grammar import Grammar
from activity.types import ActivityInputError, GrammarError, HHMMStructure, LabelMismatchError

KITCHEN = resources.files("activity") / "data" / "examples" / "kitchen_tasks.yaml"

#: a tiny grammar without roles, every step kind, a constrained top level
TINY = {
    "schema_version": 1, "name": "tiny",
    "aps": ["a", "b", "c", "d", "e"],
    "adls": {
        "X": {"steps": ["a", {"any": ["b", "c"]}, {"ap": "d", "optional": True}, "e"]},
        "Y": {"steps": [{"any_order": ["a", "b", "c"]}, {"seq": ["d", "e"], "repeat": [1, 2]}]},
        "Z": {"steps": [{"any": ["c", "d"], "repeat": [1, 2]}, {"seq": ["a", {"any": ["b", "e"]}],
                                                                 "optional": True}]},
    },
    "top": {"transitions": {"X": ["Y", "Z"], "Y": ["X"], "Z": ["Z", "X"]}, "start": ["X"], "end": ["Y", "Z"]},
}


# ---- an independent expansion of the step language (on the raw mapping, not the parser) ------
def _step_words(st, max_rep: int = 3) -> set[tuple[str, ...]]:
    if isinstance(st, str):
        return {(st,)}
    if "any_order" in st:
        base = {(a,) for a in st["any_order"]}
        lo, hi = st.get("repeat", [1, len(st["any_order"])])
    else:
        base = ({(st["ap"],)} if "ap" in st else {(a,) for a in st["any"]} if "any" in st
                else _words(st["seq"], max_rep))
        lo, hi = st.get("repeat", [1, 1])
    out: set[tuple[str, ...]] = set()
    for k in range(lo, min(hi, max_rep) + 1):
        for combo in itertools.product(sorted(base), repeat=k):
            out.add(tuple(x for w in combo for x in w))
    if st.get("optional"):
        out.add(())
    return out


def _words(steps, max_rep: int = 3) -> set[tuple[str, ...]]:
    out: set[tuple[str, ...]] = {()}
    for st in steps:
        out = {w + v for w in out for v in _step_words(st, max_rep)}
    return out


def _masks_from_words(g: Grammar, raw: dict) -> tuple[np.ndarray, np.ndarray]:
    K, M = g.n_adls, g.n_aps
    ss = np.zeros((K, M), bool)
    ts = np.zeros((K, M, M + 1), bool)
    for k, name in enumerate(g.adls):
        for w in _words(raw["adls"][name]["steps"]):
            idx = [g.aps.index(a) for a in w]
            ss[k, idx[0]] = True
            ts[k, idx[-1], M] = True
            for a in idx:
                ts[k, a, a] = True  # staying in an AP is always allowed
            for a, b in zip(idx[:-1], idx[1:]):
                ts[k, a, b] = True
    return ss, ts


def test_thesis_structure_is_bit_identical_to_before() -> None:
    """Grammar.thesis().structure() and to_dict() hashed before the rewrite (commit b735615)."""
    g = Grammar.thesis()
    h = hashlib.sha256()
    for a in g.structure():
        h.update(str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    assert h.hexdigest() == "c5ea9e839ebbe1e92f77dcbebaf57ed78af0ff75a7881e83e5b0e780cc39a4be"
    doc = json.dumps(g.to_dict(), sort_keys=True).encode()
    assert hashlib.sha256(doc).hexdigest() == "6354ffd672fb7a460ac92d61b56af99a9af44500a9e7e157704ac19d30d72dec"
    assert g.has_roles and g.top.mode == "roles"


@pytest.mark.parametrize("raw", [TINY, "kitchen", "thesis"])
def test_round_trip_yaml_grammar_dict_grammar(tmp_path, raw) -> None:
    if raw == "kitchen":
        text = KITCHEN.read_text()
    elif raw == "thesis":
        text = (resources.files("activity") / "data" / "thesis_grammar.yaml").read_text()
    else:
        text = yaml.safe_dump(raw, sort_keys=False)
    p = tmp_path / "g.yaml"
    p.write_text(text)
    g = Grammar.load(p)
    d = g.to_dict()
    back = Grammar.from_dict(d)
    assert back == g and back.to_dict() == d
    for a, b in zip(back.structure(), g.structure()):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(back.end_top(), g.end_top())
    (tmp_path / "g.json").write_text(json.dumps(d))
    assert Grammar.load(tmp_path / "g.json") == g
    (tmp_path / "g2.yaml").write_text(yaml.safe_dump(d, sort_keys=False))
    assert Grammar.load(tmp_path / "g2.yaml") == g


def test_structural_zeros_of_a_user_grammar_match_brute_force() -> None:
    g = Grammar.from_dict(TINY)
    st, tt, ss, ts = g.structure()
    ss_ref, ts_ref = _masks_from_words(g, TINY)
    np.testing.assert_array_equal(ss, ss_ref)
    np.testing.assert_array_equal(ts, ts_ref)
    # top level: explicit transitions, start and end states
    np.testing.assert_array_equal(st, [True, False, False])
    np.testing.assert_array_equal(tt, [[False, True, True], [True, False, False], [True, False, True]])
    np.testing.assert_array_equal(g.end_top(), [False, True, True])
    HHMMStructure.from_grammar(g)  # a valid engine structure
    # every ADL path of up to 5 instances allowed by the top level, enumerated, uses only
    # allowed transitions, and every allowed transition is used by one of them
    used = np.zeros_like(tt)
    for n in range(1, 6):
        for path in itertools.product(g.adls, repeat=n):
            if g.accepts_adls(list(path)):
                for a, b in zip(path[:-1], path[1:]):
                    used[g.adl_index(a), g.adl_index(b)] = True
    np.testing.assert_array_equal(used, tt)


@pytest.mark.parametrize("seed", range(3))
def test_user_grammar_samples_are_accepted(seed: int) -> None:
    g = Grammar.from_dict(TINY)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        path = g.sample_adls(rng)
        assert g.accepts_adls(path) and path[0] == "X" and path[-1] in ("Y", "Z")
        for adl in path:
            assert g.accepts(adl, g.sample_aps(adl, rng))


def test_any_without_repeat_is_one_of_then_move_on_and_any_order_is_fully_connected() -> None:
    g = Grammar.from_dict(TINY)
    _, _, _, ts = g.structure()
    ix = g.ap_index
    x = g.adl_index("X")
    assert not ts[x, ix("b"), ix("c")] and not ts[x, ix("c"), ix("b")]  # one of b, c
    assert ts[x, ix("b"), ix("d")] and ts[x, ix("c"), ix("e")]  # then on (d optional)
    y = g.adl_index("Y")
    for a, b in itertools.permutations("abc", 2):
        assert ts[y, ix(a), ix(b)], (a, b)
    assert g.accepts("Y", ["c", "a", "b", "a", "d", "e"])
    seqs = [g.sample_aps("Y", np.random.default_rng(s)) for s in range(30)]
    assert max(sum(a in "abc" for a in s) for s in seqs) == 3  # default repeat: 1..3 segments


def test_kitchen_example_needs_no_roles() -> None:
    g = Grammar.load(KITCHEN)
    assert not g.has_roles and g.approach_adls == () and g.activity_adls == g.adls
    st, tt, _, _ = g.structure()
    assert st.all() and tt.all()
    shared = set(g.ap_subset("make_coffee")) & set(g.ap_subset("make_salad")) & set(g.ap_subset("clean_table"))
    assert {"reach", "take", "put"} <= shared


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["top"]["transitions"].update(Q=["X"]), r"unknown ADLs \['Q'\]"),
    (lambda d: d["top"]["transitions"].pop("Y"), r"at least one successor .*\['Y'\]"),
    (lambda d: d["top"].update(start=["Y"], transitions={"X": ["Y"], "Y": ["Z"], "Z": ["Y"]}),
     r"\['X'\] cannot be reached"),
    (lambda d: d["top"].update(end=["X"], transitions={"X": ["Y"], "Y": ["Z"], "Z": ["Y"]}),
     r"end state"),
    (lambda d: d.update(top="ring"), "expected 'roles', 'full'"),
    (lambda d: d["top"].update(stop=["X"]), r"unknown keys \['stop'\]"),
    (lambda d: d["adls"]["X"].update(role="approach"), "need top: roles"),
    (lambda d: d["adls"]["X"]["steps"].append({"any_order": ["a", "zz"]}), "unknown AP 'zz' in 'any_order'"),
    (lambda d: d["adls"]["X"]["steps"].append({"any_order": ["a", "a"]}), "lists an AP twice"),
    (lambda d: d["adls"]["X"]["steps"].append({"any": ["a"], "seq": ["b"]}), "expected one of"),
    (lambda d: d["adls"]["X"].update(color="red"), r"unknown keys \['color'\]"),
    (lambda d: d.update(extra=1), r"unknown top-level keys \['extra'\]"),
    (lambda d: d["adls"]["X"]["steps"].append({"ap": "a", "optional": "yes"}), "optional must be true or false"),
])
def test_invalid_user_grammars_name_what_was_expected(edit, match: str) -> None:
    d = json.loads(json.dumps(TINY))
    edit(d)
    with pytest.raises(GrammarError, match=match):
        Grammar.from_dict(d)


# ---- fit + predict without roles --------------------------------------------------------------
def _tiny_data(g: Grammar, n: int, rng: np.random.Generator):
    means = np.array([[0, 0], [4, 0], [0, 4], [4, 4], [8, 0]], float)
    X, adl, ap, lengths = [], [], [], []
    for _ in range(n):
        L = 0
        path = g.sample_adls(rng, n_max=5)
        while any(a == b for a, b in zip(path[:-1], path[1:])):  # Z, Z reads as one Z in frame labels
            path = g.sample_adls(rng, n_max=5)
        for a in path:
            for p in g.sample_aps(a, rng):
                d = int(rng.integers(4, 9))
                X.append(means[g.ap_index(p)] + 0.4 * rng.standard_normal((d, 2)))
                adl += [g.adl_index(a)] * d
                ap += [g.ap_index(p)] * d
                L += d
        lengths.append(L)
    return np.vstack(X), np.array(lengths), np.array(adl), np.array(ap)


def test_hhmm_fits_and_predicts_a_user_grammar_without_roles() -> None:
    g = Grammar.from_dict(TINY)
    rng = np.random.default_rng(7)
    X, lengths, adl, ap = _tiny_data(g, 80, rng)
    m = HierarchicalHMM(g, emissions=[GaussianNode(range(2))]).fit(X, lengths, labels=(adl, ap))
    Xt, lt, adlt, apt = _tiny_data(g, 15, np.random.default_rng(8))
    pa, pp = m.predict(Xt, lt)
    assert np.mean(pp == apt) > 0.97
    assert np.mean(pa == adlt) > 0.9
    # structural zeros survive the fit
    st, tt, ss, ts = g.structure()
    assert np.all(m.params_.trans_top[~tt] == 0) and np.all(m.params_.start_top[~st] == 0)


# ---- labels of another grammar ------------------------------------------------------------------
def test_check_labels_names_the_unknown_labels() -> None:
    g = Grammar.from_dict(TINY)
    g.check_labels(["X", "Y", ""], ["a", "e"])
    with pytest.raises(LabelMismatchError, match=r"ADLs \['POUR'\].*APs \['LIFT', 'TILT'\]") as ei:
        g.check_labels(["X", "POUR", "POUR"], ["a", "LIFT", "TILT"], source="s.csv")
    assert ei.value.unknown_adls == ("POUR",) and ei.value.unknown_aps == ("LIFT", "TILT")
    assert isinstance(ei.value, GrammarError) and isinstance(ei.value, ActivityInputError)
    with pytest.raises(LabelMismatchError, match="in this order"):
        g.check_compatible(["Y", "X", "Z"], list(g.aps))
    with pytest.raises(LabelMismatchError, match=r"ADL indices \['3'\], AP indices \[\]"):
        g.check_label_indices(np.array([0, 3]), np.array([0, 4]))
    thesis = Grammar.thesis()
    with pytest.raises(LabelMismatchError, match="POUR"):
        g.check_same(thesis)
    thesis.check_same(Grammar.thesis())


def test_baselines_require_a_grammar_and_name_foreign_labels() -> None:
    for cls in (HHMMClassifier, HybridHHMMSVM, LayeredDBN, FlatHMM, TwoStageSVM):
        with pytest.raises(ActivityInputError, match="expected a grammar"):
            cls()
        with pytest.raises(ActivityInputError, match="expected a grammar"):
            cls(None)
    with pytest.raises(ActivityInputError, match="expected a grammar"):
        make_model("hhmm")
    with pytest.raises(ActivityInputError, match="expected a grammar"):
        make_model("dbn", "thesis")  # a name is not a grammar
    g = Grammar.from_dict(TINY)
    X = np.zeros((6, 26))
    with pytest.raises(LabelMismatchError, match=r"FlatHMM.fit: .*ADL indices \['5', '10'\]"):
        make_model("flat_hmm", g).fit(X, [6], (np.array([0, 0, 5, 5, 10, 1]), np.zeros(6, np.int64)))
