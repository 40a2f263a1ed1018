"""The AP/ADL grammar: which action primitives each activity is made of, and in which order.

A grammar file (YAML or JSON) lists the AP dictionary, the object classes and the ADLs. Each ADL
has ``steps``, a sequence of:

- ``"AP"``: one primitive;
- ``{any: [AP, AP, ...]}``: one of several alternatives;
- ``{seq: [step, ...], repeat: [min, max]}``: a group repeated between min and max times;
- any step may carry ``optional: true``.

Every AP of a step may last any number of frames (self-transitions are implicit). The grammar
determines each ADL's AP subset, the structural zeros of the sub-HMM's start and transition
probabilities, the top-level transitions (a session cycles approach -> activity -> retreat), and a
sampler of AP sequences used by the synthetic generator.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from activity.types import GrammarError

GRAMMAR_SCHEMA_VERSION = 1

_ROLES = ("approach", "activity", "retreat")


@dataclass(frozen=True)
class Step:
    """One grammar step (see module docstring)."""

    kind: str  # "ap", "any", "seq"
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


def _parse_step(raw: Any, aps: set[str], where: str) -> Step:
    if isinstance(raw, str):
        if raw not in aps:
            raise GrammarError(f"{where}: unknown AP {raw!r}; expected one of {sorted(aps)}")
        return Step("ap", aps=(raw,))
    if not isinstance(raw, dict):
        raise GrammarError(f"{where}: expected an AP name or a mapping, got {type(raw).__name__}")
    unknown = set(raw) - {"any", "seq", "repeat", "optional", "ap"}
    if unknown:
        raise GrammarError(f"{where}: unknown step keys {sorted(unknown)}")
    optional = bool(raw.get("optional", False))
    rep = raw.get("repeat", [1, 1])
    if isinstance(rep, int):
        rep = [rep, rep]
    if (not isinstance(rep, (list, tuple)) or len(rep) != 2
            or not all(isinstance(r, int) for r in rep) or not 1 <= rep[0] <= rep[1]):
        raise GrammarError(f"{where}: repeat must be [min, max] with 1 <= min <= max, got {rep!r}")
    if "ap" in raw:
        s = _parse_step(raw["ap"], aps, where)
        return Step("ap", aps=s.aps, repeat=(rep[0], rep[1]), optional=optional)
    if "any" in raw:
        alts = raw["any"]
        if not isinstance(alts, list) or not alts:
            raise GrammarError(f"{where}: 'any' must be a non-empty list of AP names")
        for a in alts:
            if a not in aps:
                raise GrammarError(f"{where}: unknown AP {a!r} in 'any'; expected one of {sorted(aps)}")
        return Step("any", aps=tuple(alts), repeat=(rep[0], rep[1]), optional=optional)
    if "seq" in raw:
        kids = raw["seq"]
        if not isinstance(kids, list) or not kids:
            raise GrammarError(f"{where}: 'seq' must be a non-empty list of steps")
        children = tuple(_parse_step(k, aps, f"{where}.seq[{i}]") for i, k in enumerate(kids))
        return Step("seq", children=children, repeat=(rep[0], rep[1]), optional=optional)
    raise GrammarError(f"{where}: a step mapping needs one of 'ap', 'any' or 'seq'")


def _first_last(steps: tuple[Step, ...]) -> tuple[set[str], set[str], set[tuple[str, str]], bool]:
    """Glushkov-style analysis: first APs, last APs, AP follow pairs, and nullability."""
    first: set[str] = set()
    last: set[str] = set()
    follow: set[tuple[str, str]] = set()
    nullable = True
    for st in steps:
        if st.kind in ("ap", "any"):
            f, l_, fo, nu = set(st.aps), set(st.aps), set(), False
            if st.repeat[1] > 1:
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

    Use :meth:`load` (a file) or :meth:`thesis` (the shipped grammar of Tables 5.2 and 5.3).
    APs and ADLs are indexed in file order: ``aps[j]`` is AP ``j``, ``adls[k]`` is ADL ``k``.
    """

    name: str
    aps: tuple[str, ...]
    ap_descriptions: dict[str, str] = field(compare=False)
    objects: tuple[str, ...]
    adl_specs: tuple[ADLSpec, ...]

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "<dict>") -> Grammar:
        if not isinstance(d, dict):
            raise GrammarError(f"{source}: expected a mapping at the top level, got {type(d).__name__}")
        if d.get("schema_version") != GRAMMAR_SCHEMA_VERSION:
            raise GrammarError(
                f"{source}: expected schema_version {GRAMMAR_SCHEMA_VERSION}, got {d.get('schema_version')!r}"
            )
        raw_aps = d.get("aps")
        if isinstance(raw_aps, list):
            raw_aps = {str(a): "" for a in raw_aps}
        if not isinstance(raw_aps, dict) or not raw_aps:
            raise GrammarError(f"{source}: 'aps' must be a non-empty mapping name -> description")
        aps = tuple(str(a) for a in raw_aps)
        ap_set = set(aps)
        objects = tuple(str(o) for o in d.get("objects", []))
        raw_adls = d.get("adls")
        if not isinstance(raw_adls, dict) or not raw_adls:
            raise GrammarError(f"{source}: 'adls' must be a non-empty mapping")
        specs = []
        for name, body in raw_adls.items():
            where = f"{source}: adls.{name}"
            if not isinstance(body, dict):
                raise GrammarError(f"{where}: expected a mapping, got {type(body).__name__}")
            role = body.get("role", "activity")
            if role not in _ROLES:
                raise GrammarError(f"{where}.role: expected one of {_ROLES}, got {role!r}")
            raw_steps = body.get("steps")
            if not isinstance(raw_steps, list) or not raw_steps:
                raise GrammarError(f"{where}.steps: expected a non-empty list")
            steps = tuple(_parse_step(s, ap_set, f"{where}.steps[{i}]") for i, s in enumerate(raw_steps))
            objs = tuple(str(o) for o in body.get("objects", objects if role != "activity" else []))
            for o in objs:
                if o not in objects:
                    raise GrammarError(f"{where}.objects: unknown object {o!r}; expected one of {objects}")
            if role == "activity" and not objs:
                raise GrammarError(f"{where}.objects: an activity must list the objects it may use")
            specs.append(ADLSpec(
                name=str(name), description=str(body.get("description", "")), role=role,
                objects=objs, steps=steps, approaches=tuple(body.get("approaches", ())),
            ))
        names = {s.name for s in specs}
        approaches = [s.name for s in specs if s.role == "approach"]
        fixed = []
        for s in specs:
            if s.role == "activity":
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
                objects=objects, adl_specs=tuple(fixed))
        if g.activity_adls and (not g.approach_adls or not g.retreat_adls):
            raise GrammarError(f"{source}: a grammar with activities needs approach and retreat ADLs")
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
            elif st.kind == "any":
                d = {"any": list(st.aps)}
            else:
                d = {"ap": st.aps[0]}
            if st.repeat != (1, 1):
                d["repeat"] = list(st.repeat)
            if st.optional:
                d["optional"] = True
            return d

        adls: dict[str, Any] = {}
        for s in self.adl_specs:
            body: dict[str, Any] = {"description": s.description, "role": s.role,
                                    "objects": list(s.objects),
                                    "steps": [step(x) for x in s.steps]}
            if s.approaches:
                body["approaches"] = list(s.approaches)
            adls[s.name] = body
        return {"schema_version": GRAMMAR_SCHEMA_VERSION, "name": self.name,
                "objects": list(self.objects),
                "aps": {a: self.ap_descriptions.get(a, "") for a in self.aps}, "adls": adls}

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
        return tuple(s.name for s in self.adl_specs if s.role == "activity")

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
            ADLs a session may start with (the approach ADLs).
        trans_top : bool ndarray, shape (K, K)
            Allowed ADL -> next ADL (approach -> activity -> retreat -> approach).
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

    # ---- sampling -----------------------------------------------------------------------
    def sample_aps(self, adl: str, rng: np.random.Generator) -> list[str]:
        """Draw one AP sequence (one entry per AP *segment*, no durations) of ``adl``."""
        out: list[str] = []

        def walk(steps: tuple[Step, ...]) -> None:
            for st in steps:
                if st.optional and rng.random() < 0.5:
                    continue
                n = int(rng.integers(st.repeat[0], st.repeat[1] + 1))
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
