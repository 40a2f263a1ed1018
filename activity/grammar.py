"""Two-level grammars: which sub-states (APs) each top-level state (ADL) is made of, in which
order, and which top-level state may follow which.

A grammar file (YAML or JSON; ``docs/grammar.md``) lists the AP dictionary, optional object
classes, the ADLs and, optionally, the top level. Each ADL has ``steps``, a sequence of:

- ``"AP"``: one primitive;
- ``{any: [AP, AP, ...]}``: exactly one of several alternatives, then the next step;
- ``{any_order: [AP, AP, ...]}``: these APs in any order, any number of times (fully connected
  among them), then the next step;
- ``{seq: [step, ...], repeat: [min, max]}``: a group repeated between min and max times;
- any step may carry ``optional: true`` and ``repeat``.

Every AP of a step may last any number of frames (self-transitions are implicit).

The top level (``top``) is one of

- ``roles`` (the thesis preset): ADLs carry a ``role`` (approach, activity, retreat) and a
  session cycles approach -> activity -> retreat -> approach;
- ``full``: every ADL may follow every ADL (itself included);
- ``{transitions: {ADL: [ADL, ...]} | full, start: [ADL, ...], end: [ADL, ...]}``: explicit
  allowed transitions, start and end states (``start``/``end`` default to every ADL).

Without ``top``, a grammar in which some ADL has a ``role`` uses ``roles`` (the format of the
shipped thesis grammar), any other grammar ``full``.

The grammar determines each ADL's AP subset, the structural zeros of the sub-HMM's start and
transition probabilities and of the top-level start and transition probabilities
(:meth:`Grammar.structure`), and samplers of AP and ADL sequences (synthetic data). The HHMM has
no end-of-sequence probability (a sequence may stop in any state, as in hmmlearn), so the
top-level ``end`` states constrain :meth:`Grammar.sample_adls` and :meth:`Grammar.accepts_adls`
only.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from activity.types import GrammarError, LabelMismatchError

GRAMMAR_SCHEMA_VERSION = 1

_ROLES = ("approach", "activity", "retreat")
#: top-level modes (:class:`TopLevel`)
TOP_MODES = ("roles", "full", "constrained")


@dataclass(frozen=True)
class Step:
    """One grammar step (see module docstring).

    ``kind`` is ``"ap"``, ``"any"``, ``"any_order"`` or ``"seq"``; ``aps`` holds the APs of
    the first three, ``children`` the steps of a ``seq``. ``repeat`` bounds the number of
    repetitions the sampler draws (for ``any_order``: the number of AP segments, default
    ``(1, len(aps))``).
    """

    kind: str
    aps: tuple[str, ...] = ()
    children: tuple[Step, ...] = ()
    repeat: tuple[int, int] = (1, 1)
    optional: bool = False


@dataclass(frozen=True)
class ADLSpec:
    """One activity: name, description, role, objects it may use, its steps and approaches."""

    name: str
    description: str
    role: str
    objects: tuple[str, ...]
    steps: tuple[Step, ...]
    approaches: tuple[str, ...] = ()


@dataclass(frozen=True)
class TopLevel:
    """The top level of a grammar: which ADL may start a sequence, follow another, end one.

    Parameters
    ----------
    mode : {"roles", "full", "constrained"}
        ``roles``: the thesis preset (approach -> activity -> retreat -> approach; derived from
        the ADLs' roles, ``start``/``end``/``transitions`` unused); ``full``: every transition
        allowed; ``constrained``: only ``transitions``.
    start : tuple of str
        ADLs a sequence may start with (``full``/``constrained``; empty = every ADL).
    end : tuple of str
        ADLs a sequence may end with (empty = every ADL).
    transitions : tuple of (str, tuple of str)
        ``(ADL, successors)`` pairs (``constrained`` only), in ADL order.
    """

    mode: str = "roles"
    start: tuple[str, ...] = ()
    end: tuple[str, ...] = ()
    transitions: tuple[tuple[str, tuple[str, ...]], ...] = ()


def _name_list(raw: Any, allowed: tuple[str, ...], where: str) -> tuple[str, ...]:
    if isinstance(raw, str):
        raw = [raw]
    if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
        raise GrammarError(f"{where}: expected a list of ADL names, got {raw!r}")
    bad = [x for x in raw if x not in allowed]
    if bad:
        raise GrammarError(f"{where}: unknown ADLs {bad}; expected some of {list(allowed)}")
    if len(set(raw)) != len(raw):
        raise GrammarError(f"{where}: expected each ADL once, got {raw}")
    return tuple(raw)


def _parse_top(raw: Any, adls: tuple[str, ...], source: str) -> TopLevel:
    where = f"{source}: top"
    if raw in ("roles", "full"):
        return TopLevel(str(raw))
    if isinstance(raw, str):
        raise GrammarError(f"{where}: expected 'roles', 'full' or a mapping with 'transitions', got {raw!r}")
    if not isinstance(raw, dict):
        raise GrammarError(f"{where}: expected 'roles', 'full' or a mapping, got {type(raw).__name__}")
    unknown = set(raw) - {"transitions", "start", "end"}
    if unknown:
        raise GrammarError(f"{where}: unknown keys {sorted(unknown)}; expected transitions, start, end")
    start = _name_list(raw["start"], adls, f"{where}.start") if "start" in raw else ()
    end = _name_list(raw["end"], adls, f"{where}.end") if "end" in raw else ()
    if "start" in raw and not start or "end" in raw and not end:
        raise GrammarError(f"{where}: 'start' and 'end' must name at least one ADL when given")
    tr = raw.get("transitions", "full")
    if tr == "full":
        return TopLevel("full", start, end)
    if not isinstance(tr, dict):
        raise GrammarError(f"{where}.transitions: expected 'full' or a mapping ADL -> [ADL, ...], "
                           f"got {type(tr).__name__}")
    bad = [k for k in tr if k not in adls]
    if bad:
        raise GrammarError(f"{where}.transitions: unknown ADLs {bad}; expected some of {list(adls)}")
    succ = {k: _name_list(v, adls, f"{where}.transitions.{k}") for k, v in tr.items()}
    none = [a for a in adls if not succ.get(a)]
    if none:
        raise GrammarError(
            f"{where}.transitions: expected at least one successor for every ADL, found none for {none} "
            "(the HHMM needs one; a sequence may still end there, see 'end')")
    top = TopLevel("constrained", start, end, tuple((a, succ[a]) for a in adls))
    # every ADL reachable from a start state, and able to reach an end state
    idx = {a: i for i, a in enumerate(adls)}
    A = np.zeros((len(adls), len(adls)), bool)
    for a, nxt in top.transitions:
        A[idx[a], [idx[b] for b in nxt]] = True
    s0 = np.array([not start or a in start for a in adls])
    e0 = np.array([not end or a in end for a in adls])
    for name, seed, M in (("reached from a start state", s0, A), ("followed by a path to an end state", e0, A.T)):
        reach = seed.copy()
        while True:
            new = reach | (reach.astype(np.int64) @ M.astype(np.int64) > 0)
            if (new == reach).all():
                break
            reach = new
        if not reach.all():
            raise GrammarError(f"{where}: ADLs {[a for a, r in zip(adls, reach) if not r]} cannot be {name}")
    return top


def _parse_step(raw: Any, aps: set[str], where: str) -> Step:
    if isinstance(raw, str):
        if raw not in aps:
            raise GrammarError(f"{where}: unknown AP {raw!r}; expected one of {sorted(aps)}")
        return Step("ap", aps=(raw,))
    if not isinstance(raw, dict):
        raise GrammarError(f"{where}: expected an AP name or a mapping, got {type(raw).__name__}")
    unknown = set(raw) - {"any", "any_order", "seq", "repeat", "optional", "ap"}
    if unknown:
        raise GrammarError(f"{where}: unknown step keys {sorted(unknown)}; expected one of ap, any, "
                           "any_order, seq with optional repeat and optional")
    kinds = [k for k in ("ap", "any", "any_order", "seq") if k in raw]
    if len(kinds) > 1:
        raise GrammarError(f"{where}: expected one of 'ap', 'any', 'any_order' or 'seq' in a step, found {kinds}")
    optional = raw.get("optional", False)
    if not isinstance(optional, bool):
        raise GrammarError(f"{where}: optional must be true or false, got {optional!r}")
    if "any_order" in raw:
        alts = raw["any_order"]
        if not isinstance(alts, list) or not alts:
            raise GrammarError(f"{where}: 'any_order' must be a non-empty list of AP names, got {alts!r}")
        default_rep: Any = [1, len(alts)]
    else:
        default_rep = [1, 1]
    rep = raw.get("repeat", default_rep)
    if isinstance(rep, int):
        rep = [rep, rep]
    if (not isinstance(rep, (list, tuple)) or len(rep) != 2
            or not all(isinstance(r, int) for r in rep) or not 1 <= rep[0] <= rep[1]):
        raise GrammarError(f"{where}: repeat must be [min, max] with 1 <= min <= max, got {rep!r}")
    if "ap" in raw:
        s = _parse_step(raw["ap"], aps, where)
        return Step("ap", aps=s.aps, repeat=(rep[0], rep[1]), optional=optional)
    for key in ("any", "any_order"):
        if key not in raw:
            continue
        alts = raw[key]
        if not isinstance(alts, list) or not alts:
            raise GrammarError(f"{where}: '{key}' must be a non-empty list of AP names, got {alts!r}")
        for a in alts:
            if a not in aps:
                raise GrammarError(f"{where}: unknown AP {a!r} in '{key}'; expected one of {sorted(aps)}")
        if len(set(alts)) != len(alts):
            raise GrammarError(f"{where}: '{key}' lists an AP twice: {alts}")
        return Step(key, aps=tuple(alts), repeat=(rep[0], rep[1]), optional=optional)
    if "seq" in raw:
        kids = raw["seq"]
        if not isinstance(kids, list) or not kids:
            raise GrammarError(f"{where}: 'seq' must be a non-empty list of steps")
        children = tuple(_parse_step(k, aps, f"{where}.seq[{i}]") for i, k in enumerate(kids))
        return Step("seq", children=children, repeat=(rep[0], rep[1]), optional=optional)
    raise GrammarError(f"{where}: a step mapping needs one of 'ap', 'any', 'any_order' or 'seq'")


def _first_last(steps: tuple[Step, ...]) -> tuple[set[str], set[str], set[tuple[str, str]], bool]:
    """Glushkov-style analysis: first APs, last APs, AP follow pairs, and nullability."""
    first: set[str] = set()
    last: set[str] = set()
    follow: set[tuple[str, str]] = set()
    nullable = True
    for st in steps:
        if st.kind in ("ap", "any", "any_order"):
            f, l_, fo, nu = set(st.aps), set(st.aps), set(), False
            if st.repeat[1] > 1 or st.kind == "any_order":
                fo |= {(a, b) for a in st.aps for b in st.aps}
        else:
            f, l_, fo, nu = _first_last(st.children)
            if st.repeat[1] > 1:
                fo = fo | {(a, b) for a in l_ for b in f}
        if st.optional:
            nu = True
        follow |= fo
        follow |= {(a, b) for a in last for b in f}
        if nullable:
            first |= f
        if nu:
            last |= l_
        else:
            last = set(l_)
        nullable = nullable and nu
    return first, last, follow, nullable


@dataclass(frozen=True)
class Grammar:
    """An AP dictionary, object classes and ADLs with their AP grammars.

    Use :meth:`load` (a file), :meth:`from_dict` (a mapping) or :meth:`thesis` (the shipped
    grammar of Tables 5.2 and 5.3). APs and ADLs are indexed in file order: ``aps[j]`` is AP
    ``j``, ``adls[k]`` is ADL ``k``. ``top`` is the top level (:class:`TopLevel`: the roles
    preset, fully connected or constrained). Without roles every ADL has role ``"activity"``
    (:attr:`activity_adls` is every ADL).
    """

    name: str
    aps: tuple[str, ...]
    ap_descriptions: dict[str, str] = field(compare=False)
    objects: tuple[str, ...]
    adl_specs: tuple[ADLSpec, ...]
    top: TopLevel = TopLevel()

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "<dict>") -> Grammar:
        """Build a grammar from a mapping (the parsed YAML/JSON file; see the module docstring).

        Raises
        ------
        GrammarError
            Anything invalid, naming the key, what was expected and what was found.
        """
        if not isinstance(d, dict):
            raise GrammarError(f"{source}: expected a mapping at the top level, got {type(d).__name__}")
        if d.get("schema_version") != GRAMMAR_SCHEMA_VERSION:
            raise GrammarError(
                f"{source}: expected schema_version {GRAMMAR_SCHEMA_VERSION}, got {d.get('schema_version')!r}"
            )
        unknown = set(d) - {"schema_version", "name", "objects", "aps", "adls", "top", "description"}
        if unknown:
            raise GrammarError(f"{source}: unknown top-level keys {sorted(unknown)}; expected schema_version, "
                               "name, description, objects, aps, adls, top")
        raw_aps = d.get("aps")
        if isinstance(raw_aps, list):
            if len(set(map(str, raw_aps))) != len(raw_aps):
                raise GrammarError(f"{source}: 'aps' lists an AP twice: {raw_aps}")
            raw_aps = {str(a): "" for a in raw_aps}
        if not isinstance(raw_aps, dict) or not raw_aps:
            raise GrammarError(f"{source}: 'aps' must be a non-empty mapping name -> description "
                               f"(or a list of names), got {raw_aps!r}")
        aps = tuple(str(a) for a in raw_aps)
        ap_set = set(aps)
        raw_objects = d.get("objects", [])
        if not isinstance(raw_objects, list):
            raise GrammarError(f"{source}: 'objects' must be a list of names, got {raw_objects!r}")
        objects = tuple(str(o) for o in raw_objects)
        raw_adls = d.get("adls")
        if not isinstance(raw_adls, dict) or not raw_adls:
            raise GrammarError(f"{source}: 'adls' must be a non-empty mapping name -> body, got {raw_adls!r}")
        adl_names = tuple(str(n) for n in raw_adls)
        for name, body in raw_adls.items():
            if not isinstance(body, dict):
                raise GrammarError(f"{source}: adls.{name}: expected a mapping, got {type(body).__name__}")
        has_roles = any("role" in b or "approaches" in b for b in raw_adls.values())
        top = _parse_top(d["top"], adl_names, source) if "top" in d else TopLevel("roles" if has_roles else "full")
        roles = top.mode == "roles"
        if not roles and has_roles:
            with_role = [n for n, b in raw_adls.items() if "role" in b or "approaches" in b]
            raise GrammarError(f"{source}: adls {with_role}: 'role'/'approaches' need top: roles; "
                               f"found top {top.mode!r} (remove them, or use top: roles)")
        specs = []
        for name, body in raw_adls.items():
            where = f"{source}: adls.{name}"
            keys = set(body) - {"description", "role", "objects", "steps", "approaches"}
            if keys:
                raise GrammarError(f"{where}: unknown keys {sorted(keys)}; expected description, steps, "
                                   "objects" + (", role, approaches" if roles else ""))
            role = body.get("role", "activity")
            if role not in _ROLES:
                raise GrammarError(f"{where}.role: expected one of {_ROLES}, got {role!r}")
            raw_steps = body.get("steps")
            if not isinstance(raw_steps, list) or not raw_steps:
                raise GrammarError(f"{where}.steps: expected a non-empty list, got {raw_steps!r}")
            steps = tuple(_parse_step(s, ap_set, f"{where}.steps[{i}]") for i, s in enumerate(raw_steps))
            default_objs = objects if role != "activity" else []
            raw_objs = body.get("objects", default_objs)
            if not isinstance(raw_objs, (list, tuple)):
                raise GrammarError(f"{where}.objects: expected a list of object names, got {raw_objs!r}")
            objs = tuple(str(o) for o in raw_objs)
            for o in objs:
                if o not in objects:
                    raise GrammarError(f"{where}.objects: unknown object {o!r}; expected one of {objects}")
            if roles and role == "activity" and not objs:
                raise GrammarError(f"{where}.objects: an activity must list the objects it may use")
            specs.append(ADLSpec(
                name=str(name), description=str(body.get("description", "")), role=role,
                objects=objs, steps=steps, approaches=tuple(body.get("approaches", ())),
            ))
        names = {s.name for s in specs}
        approaches = [s.name for s in specs if s.role == "approach"]
        fixed = []
        for s in specs:
            if roles and s.role == "activity":
                appr = s.approaches or tuple(a for a in approaches if a == "APPRH") or tuple(approaches[:1])
                for a in appr:
                    if a not in names or next(x for x in specs if x.name == a).role != "approach":
                        raise GrammarError(f"{source}: adls.{s.name}.approaches: {a!r} is not an approach ADL")
                s = ADLSpec(s.name, s.description, s.role, s.objects, s.steps, tuple(appr))
            first, last, _, nullable = _first_last(s.steps)
            if nullable or not last:
                raise GrammarError(f"{source}: adls.{s.name}: every path must contain an AP and be able to end")
            fixed.append(s)
        g = cls(name=str(d.get("name", "grammar")), aps=aps, ap_descriptions=dict(raw_aps),
                objects=objects, adl_specs=tuple(fixed), top=top)
        if roles and g.activity_adls and (not g.approach_adls or not g.retreat_adls):
            raise GrammarError(f"{source}: a grammar with activities needs approach and retreat ADLs "
                               f"(top: roles); found approach {list(g.approach_adls)}, retreat "
                               f"{list(g.retreat_adls)} (without roles, use top: full or top: {{transitions: ...}})")
        return g

    @classmethod
    def load(cls, path: str | Path) -> Grammar:
        """Load a grammar from a ``.yaml``/``.yml``/``.json`` file."""
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as exc:
            raise GrammarError(f"{p}: cannot read grammar file: {exc}") from exc
        try:
            data = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
        except (json.JSONDecodeError, yaml.YAMLError) as exc:
            raise GrammarError(f"{p}: not valid {'JSON' if p.suffix == '.json' else 'YAML'}: {exc}") from exc
        return cls.from_dict(data, source=str(p))

    @classmethod
    def thesis(cls) -> Grammar:
        """The shipped grammar: 19 APs and 11 ADLs of the thesis's Tables 5.2-5.3."""
        ref = resources.files("activity") / "data" / "thesis_grammar.yaml"
        return cls.from_dict(yaml.safe_load(ref.read_text()), source="thesis_grammar.yaml")

    def to_dict(self) -> dict[str, Any]:
        """The grammar as a mapping that :meth:`from_dict` reads back (schema version 1)."""

        def step(st: Step) -> Any:
            if st.kind == "ap" and st.repeat == (1, 1) and not st.optional:
                return st.aps[0]
            if st.kind == "seq":
                d: dict[str, Any] = {"seq": [step(c) for c in st.children]}
            elif st.kind in ("any", "any_order"):
                d = {st.kind: list(st.aps)}
            else:
                d = {"ap": st.aps[0]}
            default = (1, len(st.aps)) if st.kind == "any_order" else (1, 1)
            if st.repeat != default:
                d["repeat"] = list(st.repeat)
            if st.optional:
                d["optional"] = True
            return d

        roles = self.top.mode == "roles"
        adls: dict[str, Any] = {}
        for s in self.adl_specs:
            body: dict[str, Any] = {"description": s.description}
            if roles:
                body["role"] = s.role
            body["objects"] = list(s.objects)
            body["steps"] = [step(x) for x in s.steps]
            if s.approaches:
                body["approaches"] = list(s.approaches)
            adls[s.name] = body
        out: dict[str, Any] = {"schema_version": GRAMMAR_SCHEMA_VERSION, "name": self.name,
                               "objects": list(self.objects),
                               "aps": {a: self.ap_descriptions.get(a, "") for a in self.aps}, "adls": adls}
        if not roles:
            top: dict[str, Any] = {"transitions": "full" if self.top.mode == "full"
                                   else {a: list(n) for a, n in self.top.transitions}}
            if self.top.start:
                top["start"] = list(self.top.start)
            if self.top.end:
                top["end"] = list(self.top.end)
            out["top"] = top
        return out

    # ---- lookups ------------------------------------------------------------------------
    @property
    def adls(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.adl_specs)

    @property
    def n_aps(self) -> int:
        return len(self.aps)

    @property
    def n_adls(self) -> int:
        return len(self.adl_specs)

    @property
    def approach_adls(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.adl_specs if s.role == "approach")

    @property
    def retreat_adls(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.adl_specs if s.role == "retreat")

    @property
    def activity_adls(self) -> tuple[str, ...]:
        """ADLs of role ``activity`` (without roles: every ADL)."""
        return tuple(s.name for s in self.adl_specs if s.role == "activity")

    @property
    def has_roles(self) -> bool:
        """Whether the top level is the thesis's role preset (approach -> activity -> retreat)."""
        return self.top.mode == "roles"

    # ---- labels meeting the grammar ------------------------------------------------------
    def check_labels(self, adl_names: Iterable[str] = (), ap_names: Iterable[str] = (), *,
                     source: str = "labels") -> None:
        """Raise :class:`~activity.types.LabelMismatchError` if any name is not in this grammar.

        Parameters
        ----------
        adl_names, ap_names : iterable of str
            Label names found in the data (repeats allowed; ``""``/None are ignored as unlabelled).
        source : str
            What the labels come from (a file, a corpus), for the message.
        """
        seen_adl = [str(a) for a in dict.fromkeys(adl_names) if a not in (None, "")]
        seen_ap = [str(a) for a in dict.fromkeys(ap_names) if a not in (None, "")]
        bad_adl = tuple(a for a in seen_adl if a not in self.adls)
        bad_ap = tuple(a for a in seen_ap if a not in self.aps)
        if bad_adl or bad_ap:
            parts = ([f"ADLs {list(bad_adl)} (grammar ADLs: {list(self.adls)})"] if bad_adl else []) + \
                    ([f"APs {list(bad_ap)} (grammar APs: {list(self.aps)})"] if bad_ap else [])
            raise LabelMismatchError(
                f"{source}: labels unknown to grammar {self.name!r}: " + "; ".join(parts)
                + ". Use the grammar the data was labelled with (--grammar).",
                grammar=self.name, unknown_adls=bad_adl, unknown_aps=bad_ap)

    def check_label_indices(self, adl: Any, ap: Any, *, source: str = "labels") -> None:
        """Raise :class:`~activity.types.LabelMismatchError` for label indices outside the grammar.

        ``adl`` and ``ap`` are integer arrays (-1 = unlabelled); entries ``>= n_adls`` /
        ``>= n_aps`` (or ``< -1``) are reported. Non-integer input is left to the caller's
        own validation.
        """
        bad: list[tuple[str, ...]] = []
        for arr, n in ((adl, self.n_adls), (ap, self.n_aps)):
            a = np.asarray(arr)
            if a.size == 0 or not np.issubdtype(a.dtype, np.integer):
                bad.append(())
                continue
            u = np.unique(a)
            bad.append(tuple(str(int(x)) for x in u if x < -1 or x >= n))
        if bad[0] or bad[1]:
            raise LabelMismatchError(
                f"{source}: label indices outside grammar {self.name!r} ({self.n_adls} ADLs, "
                f"{self.n_aps} APs): ADL indices {list(bad[0])}, AP indices {list(bad[1])}; the labels "
                "index another grammar",
                grammar=self.name, unknown_adls=bad[0], unknown_aps=bad[1])

    def check_same(self, other: Grammar, *, source: str = "grammar") -> None:
        """Require ``other`` to be this grammar (same labels in the same order, same structure).

        Labels of ``other`` this grammar lacks (and the reverse) raise
        :class:`~activity.types.LabelMismatchError` naming them; the same labels with another
        order or structure raise :class:`GrammarError`.
        """
        if other == self:
            return
        self.check_labels(other.adls, other.aps, source=source)
        missing_adl = tuple(a for a in self.adls if a not in other.adls)
        missing_ap = tuple(a for a in self.aps if a not in other.aps)
        if missing_adl or missing_ap:
            raise LabelMismatchError(
                f"{source}: grammar {other.name!r} lacks labels of grammar {self.name!r}: ADLs "
                f"{list(missing_adl)}, APs {list(missing_ap)}", grammar=self.name,
                unknown_adls=missing_adl, unknown_aps=missing_ap)
        raise GrammarError(f"{source}: grammar {other.name!r} has the labels of grammar {self.name!r} but "
                           "another order or structure (steps, top level or objects)")

    def check_compatible(self, adl_names: Sequence[str], ap_names: Sequence[str], *,
                         source: str = "data") -> None:
        """Require label dictionaries ``adl_names``/``ap_names`` equal to this grammar's, in order.

        Unknown names raise :class:`~activity.types.LabelMismatchError` naming them; the same
        names in another order (other indices) raise it too.
        """
        self.check_labels(adl_names, ap_names, source=source)
        if tuple(adl_names) != self.adls or tuple(ap_names) != self.aps:
            missing_adl = [a for a in self.adls if a not in adl_names]
            missing_ap = [a for a in self.aps if a not in ap_names]
            raise LabelMismatchError(
                f"{source}: label dictionaries differ from grammar {self.name!r}: expected ADLs "
                f"{list(self.adls)} and APs {list(self.aps)} in this order, found {list(adl_names)} and "
                f"{list(ap_names)} (absent from the data: ADLs {missing_adl}, APs {missing_ap})",
                grammar=self.name)

    def spec(self, adl: str) -> ADLSpec:
        for s in self.adl_specs:
            if s.name == adl:
                return s
        raise GrammarError(f"unknown ADL {adl!r}; expected one of {self.adls}")

    def ap_index(self, ap: str) -> int:
        try:
            return self.aps.index(ap)
        except ValueError:
            raise GrammarError(f"unknown AP {ap!r}; expected one of {self.aps}") from None

    def adl_index(self, adl: str) -> int:
        try:
            return self.adls.index(adl)
        except ValueError:
            raise GrammarError(f"unknown ADL {adl!r}; expected one of {self.adls}") from None

    def ap_subset(self, adl: str) -> tuple[str, ...]:
        """APs that ADL ``adl`` may use, in dictionary order."""
        first, last, follow, _ = _first_last(self.spec(adl).steps)
        used = first | last | {a for pair in follow for a in pair}
        return tuple(a for a in self.aps if a in used)

    def adls_for_object(self, obj: str) -> tuple[str, ...]:
        return tuple(s.name for s in self.adl_specs if s.role == "activity" and obj in s.objects)

    # ---- structure masks ----------------------------------------------------------------
    def structure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Structural non-zeros of the HHMM parameters.

        Returns
        -------
        start_top : bool ndarray, shape (K,)
            ADLs a sequence may start with (``roles``: the approach ADLs; otherwise ``top.start``,
            default all).
        trans_top : bool ndarray, shape (K, K)
            Allowed ADL -> next ADL (``roles``: approach -> activity -> retreat -> approach;
            ``full``: all; ``constrained``: ``top.transitions``).
        start_sub : bool ndarray, shape (K, M)
            APs each ADL may start with.
        trans_sub : bool ndarray, shape (K, M, M + 1)
            Allowed AP -> AP transitions within each ADL (self-transitions included); the last
            column marks the APs after which the ADL may end.
        """
        K, M = self.n_adls, self.n_aps
        start_top = np.zeros(K, bool)
        trans_top = np.zeros((K, K), bool)
        start_sub = np.zeros((K, M), bool)
        trans_sub = np.zeros((K, M, M + 1), bool)
        has_activities = bool(self.activity_adls)
        for k, s in enumerate(self.adl_specs):
            first, last, follow, _ = _first_last(s.steps)
            for a in first:
                start_sub[k, self.ap_index(a)] = True
            for a in self.ap_subset(s.name):
                trans_sub[k, self.ap_index(a), self.ap_index(a)] = True
            for a, b in follow:
                trans_sub[k, self.ap_index(a), self.ap_index(b)] = True
            for a in last:
                trans_sub[k, self.ap_index(a), M] = True
            if s.role == "approach" or not has_activities:
                start_top[k] = True
        if not self.has_roles:
            start_top[:] = not self.top.start
            for a in self.top.start:
                start_top[self.adl_index(a)] = True
            if self.top.mode == "full":
                trans_top[:] = True
            else:
                for a, nxt in self.top.transitions:
                    for b in nxt:
                        trans_top[self.adl_index(a), self.adl_index(b)] = True
            return start_top, trans_top, start_sub, trans_sub
        for k, s in enumerate(self.adl_specs):
            if not has_activities:
                trans_top[k, :] = True
            elif s.role == "approach":
                for j, t in enumerate(self.adl_specs):
                    if t.role == "activity" and s.name in t.approaches:
                        trans_top[k, j] = True
            elif s.role == "activity":
                for j, t in enumerate(self.adl_specs):
                    if t.role == "retreat":
                        trans_top[k, j] = True
            else:
                for j, t in enumerate(self.adl_specs):
                    if t.role == "approach":
                        trans_top[k, j] = True
        return start_top, trans_top, start_sub, trans_sub

    def end_top(self) -> np.ndarray:
        """Bool (K,): ADLs a sequence may end with (``roles``: the retreat ADLs, or all without
        activities; otherwise ``top.end``, default all).

        Not part of :meth:`structure`: the HHMM has no end-of-sequence probability. Used by
        :meth:`sample_adls` and :meth:`accepts_adls`.
        """
        K = self.n_adls
        if self.has_roles:
            if not self.activity_adls:
                return np.ones(K, bool)
            return np.array([s.role == "retreat" for s in self.adl_specs])
        if not self.top.end:
            return np.ones(K, bool)
        return np.array([a in self.top.end for a in self.adls])

    # ---- sampling -----------------------------------------------------------------------
    def sample_aps(self, adl: str, rng: np.random.Generator) -> list[str]:
        """Draw one AP sequence (one entry per AP *segment*, no durations) of ``adl``."""
        out: list[str] = []

        def walk(steps: tuple[Step, ...]) -> None:
            for st in steps:
                if st.optional and rng.random() < 0.5:
                    continue
                n = int(rng.integers(st.repeat[0], st.repeat[1] + 1))
                if st.kind == "any_order":  # n segments, each a different AP than the one before
                    prev = None
                    for _ in range(n):
                        pool = [a for a in st.aps if a != prev] or list(st.aps)
                        prev = str(pool[int(rng.integers(len(pool)))])
                        out.append(prev)
                    continue
                for _ in range(n):
                    if st.kind == "seq":
                        walk(st.children)
                    else:
                        out.append(str(st.aps[int(rng.integers(len(st.aps)))]))

        walk(self.spec(adl).steps)
        # consecutive equal APs form one segment
        merged = [a for i, a in enumerate(out) if i == 0 or a != out[i - 1]]
        return merged

    def accepts(self, adl: str, aps: list[str]) -> bool:
        """Whether a run-length-encoded AP sequence is allowed by the structure of ``adl``."""
        _, _, start_sub, trans_sub = self.structure()
        k = self.adl_index(adl)
        if not aps:
            return False
        idx = [self.ap_index(a) for a in aps]
        if not start_sub[k, idx[0]]:
            return False
        for a, b in zip(idx[:-1], idx[1:]):
            if not trans_sub[k, a, b]:
                return False
        return bool(trans_sub[k, idx[-1], self.n_aps])

    def sample_adls(self, rng: np.random.Generator, n_max: int = 8) -> list[str]:
        """Draw a sequence of ADL instances allowed by the top level (a start state, allowed
        transitions, an end state), of at most ``n_max`` instances.

        Each next ADL is drawn uniformly among the allowed successors; the walk stops at an end
        state with probability 1/2 (always at ``n_max`` if it is an end state). Retries until
        the walk ends in an end state (a :class:`GrammarError` after 1000 tries).
        """
        st, tt, _, _ = self.structure()
        end = self.end_top()
        for _ in range(1000):
            k = int(rng.choice(np.flatnonzero(st)))
            out = [k]
            while len(out) < n_max and not (end[k] and rng.random() < 0.5):
                k = int(rng.choice(np.flatnonzero(tt[k])))
                out.append(k)
            if end[out[-1]]:
                return [self.adls[i] for i in out]
        raise GrammarError(f"grammar {self.name!r}: no top-level path of at most {n_max} ADLs ends in an end state")

    def accepts_adls(self, adls: Sequence[str]) -> bool:
        """Whether a sequence of ADL instances starts, continues and ends as the top level allows."""
        if not adls:
            return False
        st, tt, _, _ = self.structure()
        idx = [self.adl_index(a) for a in adls]
        if not st[idx[0]] or not self.end_top()[idx[-1]]:
            return False
        return all(tt[a, b] for a, b in zip(idx[:-1], idx[1:]))
