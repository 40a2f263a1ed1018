from __future__ import annotations

import numpy as np
import pytest

from activity.grammar import Grammar
from activity.types import GrammarError


def test_thesis_grammar_sizes() -> None:
    g = Grammar.thesis()
    assert g.n_aps == 19 and g.n_adls == 11
    assert set(g.approach_adls) == {"APPRH", "APTWH"} and g.retreat_adls == ("RETRT",)
    for single in ("APPRH", "APTWH", "RETRT"):
        assert g.ap_subset(single) == (single,)


def test_pour_and_drink_differ_by_mvtou() -> None:
    g = Grammar.thesis()
    assert set(g.ap_subset("DRINK")) - set(g.ap_subset("POUR")) == {"MVTOU"}
    assert g.accepts("POUR", ["GRMID", "LIFT", "TILT", "UNTLT", "PUTBK", "RELSE"])
    assert not g.accepts("POUR", ["GRMID", "LIFT", "MVTOU", "TILT", "UNTLT", "PUTBK", "RELSE"])
    assert g.accepts("DRINK", ["GRHDL", "LIFT", "MVTOU", "TILT", "UNTLT", "PUTBK", "RELSE"])


def test_structure_masks_are_consistent() -> None:
    g = Grammar.thesis()
    st, tt, ss, ts = g.structure()
    assert st.shape == (11,) and tt.shape == (11, 11) and ss.shape == (11, 19) and ts.shape == (11, 19, 20)
    for k, adl in enumerate(g.adls):
        used = [g.ap_index(a) for a in g.ap_subset(adl)]
        outside = np.setdiff1d(np.arange(19), used)
        assert not ss[k, outside].any() and not ts[k, outside].any() and not ts[k, :, outside].any()
        assert ts[k, used, -1].any(), f"{adl} has no way to end"
        assert tt[k].any(), f"{adl} has no successor"


@pytest.mark.parametrize("seed", range(5))
def test_sampled_sequences_are_accepted(seed: int) -> None:
    g = Grammar.thesis()
    rng = np.random.default_rng(seed)
    for adl in g.adls:
        assert g.accepts(adl, g.sample_aps(adl, rng))


def test_tluse_repeats_raise_lower() -> None:
    g = Grammar.thesis()
    seq = g.sample_aps("TLUSE", np.random.default_rng(0))
    assert seq.count("RAITL") >= 2 and seq.count("LWRTL") >= 2


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"schema_version": 1, "aps": {"A": ""}, "adls": {"X": {"role": "approach", "steps": ["B"]}}}, "unknown AP"),
        ({"schema_version": 2, "aps": {"A": ""}, "adls": {}}, "schema_version"),
        ({"schema_version": 1, "aps": {"A": ""}, "adls": {"X": {"role": "approach", "steps": [{"ap": "A", "optional": True}]}}}, "able to end"),
        ({"schema_version": 1, "aps": {"A": ""}, "adls": {"X": {"role": "approach", "steps": [{"any": "A"}]}}}, "non-empty list"),
        ({"schema_version": 1, "aps": {"A": ""}, "adls": {"X": {"role": "bogus", "steps": ["A"]}}}, "role"),
        ([1, 2], "mapping"),
    ],
)
def test_invalid_grammars_raise(bad: object, match: str) -> None:
    with pytest.raises(GrammarError, match=match):
        Grammar.from_dict(bad)  # type: ignore[arg-type]
