"""activity.datasets: mobility simulators (the thesis's Chapters 3-4), grammars, mixed nodes."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from activity import HHMMStructure, HierarchicalHMM
from activity.datasets import (
    GRAMMAR_FILES,
    count_emission_parameters,
    load_map,
    load_mobility_grammar,
    make_motion_primitive_corpus,
    make_walker_map_corpus,
    mobility_emissions,
)
from activity.types import ActivityInputError

SEED = 5


def _make(setting: str, **kw):
    if setting == "walker-map":
        return make_walker_map_corpus(random_state=SEED, **kw)
    return make_motion_primitive_corpus(setting.split("-")[0], random_state=SEED, **kw)


SETTINGS = tuple(GRAMMAR_FILES)


@pytest.mark.parametrize("setting", SETTINGS)
def test_seeded_and_deterministic(setting):
    a, b = _make(setting, n_users=2, n_days=2), _make(setting, n_users=2, n_days=2)
    np.testing.assert_array_equal(a.X, b.X)
    np.testing.assert_array_equal(a.ap, b.ap)
    c = (make_walker_map_corpus(2, 2, random_state=SEED + 1) if setting == "walker-map"
         else make_motion_primitive_corpus(setting.split("-")[0], 2, 2, random_state=SEED + 1))
    assert a.X.shape != c.X.shape or not np.allclose(a.X, c.X)
    # a day does not depend on how many other days / users were drawn
    big = _make(setting, n_users=3, n_days=3)
    n0 = int(a.lengths[0])
    np.testing.assert_array_equal(big.X[:n0], a.X[:n0])


@pytest.mark.parametrize("setting", SETTINGS)
def test_shapes_dtypes_and_node_values(setting):
    c = _make(setting, n_users=2, n_days=2)
    g = load_mobility_grammar(c.grammar_name)
    n = int(c.lengths.sum())
    assert c.X.shape == (n, len(c.feature_names)) and c.X.dtype == np.float64
    assert c.adl.dtype == np.int64 and c.ap.dtype == np.int64 and c.lengths.dtype == np.int64
    assert c.adl.shape == c.ap.shape == (n,)
    assert c.position_m.shape == (n, 2)
    assert 0 <= c.adl.min() and c.adl.max() < g.n_adls and c.ap.max() < g.n_aps
    assert np.isfinite(c.X).all()
    (rf, n_rf), (loc, n_loc) = c.categorical_columns
    assert n_rf == 2 and n_loc == 19
    assert set(np.unique(c.X[:, rf])) <= {0.0, 1.0}
    codes = c.X[:, loc]
    assert np.array_equal(codes, np.round(codes)) and codes.min() >= 0 and codes.max() < 19
    theta = c.X[:, c.feature_names.index("theta")]
    assert theta.min() >= -0.75 * np.pi and theta.max() < 1.25 * np.pi
    assert len(c.gaussian_columns) == (4 if setting == "walker-map" else 3)
    assert c.frame_users.shape == (n,)


@pytest.mark.parametrize("setting", SETTINGS)
def test_every_label_sequence_is_accepted_by_its_grammar(setting):
    c = _make(setting, n_users=3, n_days=3)
    g = load_mobility_grammar(c.grammar_name)
    g.check_labels([g.adls[i] for i in np.unique(c.adl)], [g.aps[j] for j in np.unique(c.ap)])
    g.check_label_indices(c.adl, c.ap)
    ends = np.cumsum(c.lengths)
    for e, n in zip(ends, c.lengths):
        a, p = c.adl[e - n:e], c.ap[e - n:e]
        starts = np.r_[0, np.flatnonzero(np.diff(a)) + 1]
        stops = np.r_[starts[1:], n]
        assert g.accepts_adls([g.adls[a[s]] for s in starts])
        for s0, s1 in zip(starts, stops):
            seg = p[s0:s1]
            rle = [g.aps[seg[0]]] + [g.aps[x] for i, x in enumerate(seg[1:]) if x != seg[i]]
            assert g.accepts(g.adls[a[s0]], rle), (g.adls[a[s0]], rle)


def test_thesis_tables_paths():
    """Table 3.1's junction paths and Table 4.3's motion primitives (with its two corrections)."""
    g3 = load_mobility_grammar("walker-map")
    assert g3.accepts("tokit", ["J01", "J07", "J08", "J02"])
    assert g3.accepts("tokit", ["J04", "J11", "J08", "J02"])
    assert g3.accepts("toliv", ["J05", "J12", "J09", "J07", "J08", "J11", "J04"])
    assert not g3.accepts("tobed", ["J07", "J01", "J03"])
    g4 = load_mobility_grammar("walker-motion")
    assert g4.accepts("LAU", "GSS TL GSE TL GSN TR GSE TL GSN".split())
    assert g4.accepts("LAU", "GSE TL GSN TR GSE TL GSN".split())
    assert g4.accepts("BED", "GSS TR GSW TR GSN".split())
    assert "SU" not in load_mobility_grammar("wheelchair-motion").aps
    mp = load_map("home-junctions")
    assert len(mp.junctions) == 12 and len(mp.locations) == 6 and mp.n_cells == 19
    assert all(tuple(sorted(e)) in {tuple(sorted(x)) for x in mp.edges}
               for r in mp.routes for e in zip(r["junctions"][:-1], r["junctions"][1:]))
    assert load_map("home-motion").n_cells == 19
    with pytest.raises(ActivityInputError):
        load_mobility_grammar("walker")


def test_motion_primitives_follow_geometry():
    """Go-straight APs move along their heading; turns keep the position and turn by 90 degrees."""
    c = make_motion_primitive_corpus("wheelchair", 1, 2, random_state=SEED)
    g = load_mobility_grammar(c.grammar_name)
    d = np.diff(c.position_m, axis=0)
    ap = c.ap[1:]
    same = c.ap[1:] == c.ap[:-1]
    for name, v in (("GSE", (1, 0)), ("GSN", (0, 1)), ("GSW", (-1, 0)), ("GSS", (0, -1))):
        m = same & (ap == g.ap_index(name))
        assert m.any() and (d[m] @ np.array(v, float) > 0).all()
    for name in ("TL", "TR"):
        m = same & (ap == g.ap_index(name))
        assert np.allclose(d[m], 0.0)
    jx = c.feature_names.index("JYx")
    assert c.X[c.ap == g.ap_index("TL"), jx].mean() < -0.3 < 0.3 < c.X[c.ap == g.ap_index("TR"), jx].mean()


def test_tiny_hhmm_beats_chance_and_em_is_monotone():
    c = make_motion_primitive_corpus("wheelchair", 3, 2, random_state=SEED)
    g = load_mobility_grammar(c.grammar_name)
    tr = c.users != 2
    Xtr, Ltr, labtr = c.subset(tr)
    Xte, Lte, (ate, pte) = c.subset(~tr)
    m = HierarchicalHMM(g, emissions=mobility_emissions(c, "ap"), random_state=0).fit(Xtr, Ltr, labels=labtr)
    a, p = m.predict(Xte, Lte)
    chance_adl = np.bincount(ate).max() / ate.size  # majority class
    chance_ap = np.bincount(pte).max() / pte.size
    assert (a == ate).mean() > chance_adl + 0.3
    assert (p == pte).mean() > chance_ap + 0.3
    # unsupervised EM from the supervised start: log-likelihood never drops
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        em = HierarchicalHMM(g, emissions=m.emissions_, n_iter=6, tol=0.0, init_emissions=False,
                             random_state=0)
        warnings.simplefilter("ignore", UserWarning)  # "did not converge" with tol=0
        em.fit(Xtr, Ltr)
    hist = np.asarray(em.monitor_.history)
    assert hist.size >= 3
    assert (np.diff(hist) >= -1e-6 * np.abs(hist[:-1])).all(), hist


@pytest.mark.parametrize("setting", SETTINGS)
def test_eq45_vs_eq46_parameter_count(setting):
    c = _make(setting, n_users=1, n_days=1)
    g = load_mobility_grammar(c.grammar_name)
    used = HHMMStructure.from_grammar(g).ap_mask()
    n_ap = int(used.any(axis=0).sum())
    n_pair = int(used.sum())
    d = len(c.gaussian_columns)
    per_group = d + d * (d + 1) // 2 + (2 - 1) + (19 - 1)
    p46 = count_emission_parameters(mobility_emissions(c, "ap"), used)
    p45 = count_emission_parameters(mobility_emissions(c, "adl_ap"), used)
    assert p46 == n_ap * per_group
    assert p45 == n_pair * per_group
    assert n_pair > n_ap  # some AP is shared by several ADLs (e.g. J07, GSS, TL)
    # the same counts from the fitted models
    X, L, lab = c.subset(np.ones(c.n_sequences, bool))
    for cond, p in (("eq4.6", p46), ("eq4.5", p45)):
        m = HierarchicalHMM(g, emissions=mobility_emissions(c, cond)).fit(X, L, labels=lab)
        assert count_emission_parameters(m.emissions_) == p
        assert {n.condition for n in m.emissions_} == {"ap" if cond == "eq4.6" else "adl_ap"}
