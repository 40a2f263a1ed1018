"""Folds, one-trip sequences and the L-DBN ablation of the mobility comparison (docs/mobility.md)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from activity.baselines import LayeredDBN
from activity.datasets import load_mobility_grammar, mobility_emissions
from activity.datasets.evaluation import (
    make_mobility_corpus,
    mobility_folds,
    run_mobility_comparison,
    unconstrained_grammar,
)
from activity.types import ActivityInputError


def test_louo_folds_hold_out_each_user_once():
    c = make_mobility_corpus("wheelchair-motion", n_users=3, n_days=2, random_state=3)
    folds = mobility_folds(c, "louo")
    assert len(folds) == 3
    tested = np.sum([m for _, m in folds], axis=0)
    assert np.all(tested == 1)
    for _, test in folds:
        assert np.unique(c.users[test]).size == 1
        assert not set(c.users[test]) & set(c.users[~test])


def test_half_folds_split_every_users_days_in_two_equal_sets():
    c = make_mobility_corpus("wheelchair-motion", n_users=2, n_days=4, random_state=3)
    folds = mobility_folds(c, "half")
    assert len(folds) == 2
    assert np.all(np.sum([m for _, m in folds], axis=0) == 1)  # every sequence tested once
    for _, test in folds:
        for u in (0, 1):
            # every user in both the training and the test half, two days each
            assert np.sum(test & (c.users == u)) == 2 and np.sum(~test & (c.users == u)) == 2
        assert not set(c.days[test]) & set(c.days[~test])


def test_half_needs_two_days_and_protocol_is_checked():
    c = make_mobility_corpus("wheelchair-motion", n_users=2, n_days=1, random_state=3)
    with pytest.raises(ActivityInputError, match="2 days"):
        mobility_folds(c, "half")
    with pytest.raises(ActivityInputError, match="protocol"):
        mobility_folds(c, "kfold")
    with pytest.raises(ActivityInputError, match="protocol"):
        run_mobility_comparison("wheelchair-motion", protocol="kfold", models=("hhmm",))


@pytest.mark.parametrize("setting", ["walker-map", "walker-motion", "wheelchair-motion"])
def test_one_trip_per_sequence_has_no_wga_to_rw_junction(setting):
    c = make_mobility_corpus(setting, n_users=2, n_days=3, random_state=5, trips_per_day=(1, 1))
    g = load_mobility_grammar(c.grammar_name)
    rw, wga = g.adl_index("RW"), g.adl_index("WGA")
    nav = {g.adl_index(a) for a in g.adls if a not in ("RW", "WGA", "SU", "SD", "GAN")}
    start = 0
    for n in c.lengths:
        a = c.adl[start:start + n]
        runs = a[np.r_[True, np.diff(a) != 0]]
        assert runs[0] == rw and runs[-1] == wga
        assert np.sum(runs == rw) == 1 and np.sum(runs == wga) == 1
        assert sum(int(r) in nav for r in runs) == 1
        start += int(n)
    chained = make_mobility_corpus(setting, n_users=2, n_days=3, random_state=5)
    a = chained.adl
    assert np.any((a[:-1] == wga) & (a[1:] == rw))  # the default days chain trips


def test_unconstrained_grammar_drops_the_zeros_only():
    g = load_mobility_grammar("walker-map")
    u = unconstrained_grammar(g)
    assert u.adls == g.adls and u.aps == g.aps
    assert all(set(u.ap_subset(a)) == set(g.aps) for a in u.adls)
    st_top, tr_top, st_sub, tr_sub = u.structure()
    g_top, g_tr, g_st, g_sub = g.structure()
    assert tr_top.all() and st_top.all()
    assert np.all(tr_sub >= g_sub) and tr_sub.sum() > g_sub.sum()


def test_free_dbn_can_use_aps_outside_the_adl_and_em_changes_it():
    c = make_mobility_corpus("wheelchair-motion", n_users=2, n_days=1, random_state=2)
    g = load_mobility_grammar(c.grammar_name)
    X, L, lab = c.subset(c.users == 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        strict = LayeredDBN(g, emissions=mobility_emissions(c)).fit(X, L, lab)
        free = LayeredDBN(unconstrained_grammar(g), emissions=mobility_emissions(c)).fit(X, L, lab)
        em = LayeredDBN(unconstrained_grammar(g), n_iter=2, emissions=mobility_emissions(c)).fit(X, L, lab)
    # the grammar-masked DBN has states only for each ADL's own APs; the free one for every pair
    assert strict.state_adl_.size == sum(len(g.ap_subset(a)) for a in g.adls)
    assert free.state_adl_.size == g.n_adls * g.n_aps
    assert not np.allclose(free.A_, em.A_)


def test_comparison_runs_on_half_protocol_and_records_it():
    r = run_mobility_comparison("wheelchair-motion", random_state=4, n_users=2, n_days=2,
                                models=("hhmm", "dbn_free"), protocol="half")
    assert r["protocol_name"] == "half" and r["trips_per_day"] == [3, 5]
    n = r["corpus"]["frames"]
    for m in ("hhmm", "dbn_free"):
        assert np.array(r["confusion"][m]["offline"]["adl"]).sum() == n  # every frame tested once
    assert [f["held_out"] for f in r["info"]["hhmm"]] == ["days second half", "days first half"]


def test_start_location_none_takes_every_route_in_turn():
    from activity.datasets import load_map

    mp = load_map("home-motion")
    n = len(mp.routes)
    c = make_mobility_corpus("walker-motion", n_users=2, n_days=n, random_state=1, trips_per_day=(1, 1),
                             start_location=None)
    g = load_mobility_grammar(c.grammar_name)
    nav = [a for a in g.adls if a not in ("RW", "WGA", "SU", "SD", "GAN")]
    for u in (0, 1):
        seen, start = [], 0
        for nn, uu in zip(c.lengths, c.users):
            if uu == u:
                a = c.adl[start:start + nn]
                seen.append(next(g.adls[i] for i in a if g.adls[i] in nav))
            start += int(nn)
        # every route once per user (the navigational ADLs of the map's routes, with multiplicity)
        assert sorted(seen) == sorted(r["adl"] for r in mp.routes)
    with pytest.raises(ActivityInputError, match="start_location"):
        make_mobility_corpus("walker-motion", n_users=1, n_days=1, start_location="ATTIC")


def test_mixed_nodes_condition_location_on_the_adl():
    r = run_mobility_comparison("wheelchair-motion", random_state=4, n_users=2, n_days=1,
                                models=("hhmm", "hhmm_mixed"))
    n_ap, n_mixed = (r["info"][m][0]["emission_parameters"] for m in ("hhmm", "hhmm_mixed"))
    assert n_mixed > n_ap  # the categorical nodes get one group per (ADL, AP) instead of per AP
