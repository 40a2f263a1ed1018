"""Seeded simulators of the thesis's mobility ADLs (Chapters 3 and 4): walker and wheelchair.

Two settings, both on a home map shipped as data (``activity/data/mobility_maps.yaml``) with a
grammar shipped as a grammar file (``activity/data/mobility_*.yaml``):

- ``walker-map`` (Chapter 3, Table 3.1): a power-walker user walks between six locations of
  interest on a 12-junction topological map; navigational ADLs are destinations made of "walk
  towards junction n" APs; observations two infra-red proximity sensors (IRt torso, IRw legs,
  V), two handle strain gauges (LSG, RSG, kg), the RF switch (0/1), the location cell (19) and
  the orientation.
- ``walker-motion`` / ``wheelchair-motion`` (Chapter 4, Tables 4.1-4.3): navigational ADLs made
  of motion primitives (go straight N/S/E/W, turn left/right); the walker observes LSG, RSG,
  the wheelchair the joystick (JYx lateral, +right; JYy forward; -1..1), both the orientation,
  the RF switch and the location cell (19).

A day is one sequence: trips chained from the bedroom along the routes of the tables, each trip
``RW, SU, [GAN], <navigation>, [GAN], SD, WGA`` (the wheelchair has no SU / SD). Every user has
a profile (speed, sensor gains, noise, durations). Randomness: one stream per (seed, setting,
user) for the profile and one per (seed, setting, user, day) for the day, so a corpus is a pure
function of its arguments and a day does not depend on how many other days were drawn.

Conventions: see :mod:`activity.datasets.types` (metres, radians, wrapped headings).
"""

from __future__ import annotations

import logging
from functools import cache
from importlib import resources

import numpy as np
import yaml

from activity.datasets.types import MobilityCorpus, TopologicalMap, UserProfile
from activity.grammar import Grammar
from activity.types import ActivityInputError

log = logging.getLogger(__name__)

__all__ = [
    "GRAMMAR_FILES",
    "load_map",
    "load_mobility_grammar",
    "make_motion_primitive_corpus",
    "make_walker_map_corpus",
    "wrap_heading",
]

#: grammar name -> shipped file (activity/data/)
GRAMMAR_FILES: dict[str, str] = {
    "walker-map": "mobility_walker_map.yaml",
    "walker-motion": "mobility_walker_motion.yaml",
    "wheelchair-motion": "mobility_wheelchair_motion.yaml",
}
_SETTING_ID = {"walker-map": 1, "walker-motion": 2, "wheelchair-motion": 3}
_HEADING_LO = -0.75 * np.pi
_RF_PRESS = 0.4  # fraction of an RW / WGA AP during which the switch is held
_RF_FLIP = 0.02  # switch read error per frame
_LOC_NOISE_M = 0.25  # localiser position noise (std, m)
_HEADING_NOISE = np.deg2rad(6.0)


def wrap_heading(theta: np.ndarray) -> np.ndarray:
    """Headings (rad) wrapped into ``[-3 pi / 4, 5 pi / 4)``."""
    return (np.asarray(theta, dtype=np.float64) - _HEADING_LO) % (2 * np.pi) + _HEADING_LO


def load_mobility_grammar(name: str) -> Grammar:
    """A shipped mobility grammar by name: ``walker-map``, ``walker-motion``, ``wheelchair-motion``."""
    if name not in GRAMMAR_FILES:
        raise ActivityInputError(f"mobility grammar: expected one of {tuple(GRAMMAR_FILES)}, got {name!r}")
    return _grammar(name)


@cache
def _grammar(name: str) -> Grammar:
    ref = resources.files("activity") / "data" / GRAMMAR_FILES[name]
    return Grammar.from_dict(yaml.safe_load(ref.read_text()), source=GRAMMAR_FILES[name])


@cache
def _maps_raw() -> dict:
    ref = resources.files("activity") / "data" / "mobility_maps.yaml"
    return yaml.safe_load(ref.read_text())["maps"]


def load_map(name: str) -> TopologicalMap:
    """A shipped map: ``home-junctions`` (Chapter 3) or ``home-motion`` (Chapter 4)."""
    raw = _maps_raw()
    if name not in raw:
        raise ActivityInputError(f"map: expected one of {tuple(raw)}, got {name!r}")
    m = raw[name]
    junctions = {int(k): (float(v[0]), float(v[1])) for k, v in (m.get("junctions") or {}).items()}
    locs = {k: (float(v["centre"][0]), float(v["centre"][1])) for k, v in m["locations"].items()}
    door = {k: int(v["junction"]) for k, v in m["locations"].items() if "junction" in v}
    routes = []
    for r in m["routes"]:
        if "junctions" in r:
            pts = [locs[r["from"]]] + [junctions[j] for j in r["junctions"]] + [locs[r["to"]]]
            routes.append({"from": r["from"], "to": r["to"], "adl": r["adl"],
                           "junctions": tuple(int(j) for j in r["junctions"]),
                           "points": np.array(pts, dtype=np.float64)})
        else:
            routes.append({"from": r["from"], "to": r["to"], "adl": r["adl"], "junctions": (),
                           "points": np.array(r["points"], dtype=np.float64)})
    return TopologicalMap(
        name=name, junctions=junctions, edges=tuple((int(a), int(b)) for a, b in m.get("edges", [])),
        locations=locs, location_junction=door,
        cell_names=tuple(c["name"] for c in m["cells"]),
        cell_centres=np.array([c["centre"] for c in m["cells"]], dtype=np.float64),
        routes=tuple(routes))


# ---- users -----------------------------------------------------------------------------------
def _profile(seed: int, setting: str, user: int, n_sensors: int) -> UserProfile:
    rng = np.random.default_rng([seed, _SETTING_ID[setting], user, 0])
    return UserProfile(
        user=user,
        speed_mps=float(rng.uniform(0.35, 0.75) if setting != "wheelchair-motion" else rng.uniform(0.6, 1.0)),
        gains=rng.uniform(0.75, 1.25, n_sensors),
        noise_scale=float(rng.uniform(0.8, 1.5)),
        support_s=float(rng.uniform(2.0, 4.0)),
        turn_s=float(rng.uniform(1.5, 3.0)),
    )


# ---- kinematics ------------------------------------------------------------------------------
def _walk(a: np.ndarray, b: np.ndarray, speed: float, dt: float, rng: np.random.Generator
          ) -> np.ndarray:
    """Positions (n, 2) from ``a`` towards ``b`` (excluding ``a``, reaching ``b``) at ~``speed``."""
    dist = float(np.linalg.norm(b - a))
    v = speed * float(rng.uniform(0.85, 1.15))
    n = max(1, int(round(dist / (v * dt))))
    t = np.arange(1, n + 1) / n
    return a + t[:, None] * (b - a)


def _heading(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arctan2(b[1] - a[1], b[0] - a[0]))


def _dur(mean_s: float, dt: float, rng: np.random.Generator, lo: int = 2) -> int:
    return max(lo, int(round(mean_s * float(rng.lognormal(0.0, 0.2)) / dt)))


class _Day:
    """Accumulates the frames of one sequence: AP label, ADL label, kind, phase, position, heading."""

    def __init__(self, grammar: Grammar) -> None:
        self.g = grammar
        self.adl: list[int] = []
        self.ap: list[int] = []
        self.kind: list[str] = []
        self.phase: list[float] = []
        self.turn: list[float] = []  # signed heading rate (rad/s), + = left
        self.pos: list[np.ndarray] = []
        self.head: list[float] = []

    def add(self, adl: str, ap: str, kind: str, pos: np.ndarray, head: np.ndarray,
            turn: np.ndarray | None = None) -> None:
        n = pos.shape[0]
        self.adl += [self.g.adl_index(adl)] * n
        self.ap += [self.g.ap_index(ap)] * n
        self.kind += [kind] * n
        self.phase += list((np.arange(n) + 0.5) / n)
        self.turn += list(np.zeros(n) if turn is None else turn)
        self.pos += list(pos)
        self.head += list(head)


def _static(day: _Day, adl: str, ap: str, kind: str, at: np.ndarray, head: float, n: int) -> None:
    day.add(adl, ap, kind, np.repeat(at[None], n, axis=0), np.full(n, head))


def _gan(day: _Day, at: np.ndarray, head: float, prof: UserProfile, dt: float,
         rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """Local navigation in a room: a slow random walk around ``at``; returns the end pose."""
    n = _dur(10.0, dt, rng, lo=4)
    h = head + np.cumsum(rng.normal(0.0, 0.5, n))
    step = 0.5 * prof.speed_mps * dt
    p = at + np.cumsum(step * np.stack([np.cos(h), np.sin(h)], axis=1), axis=0)
    p = at + np.clip(p - at, -1.0, 1.0)
    rate = np.gradient(h) / dt
    day.add("GAN", "GAN", "gan", p, h, rate)
    return at.copy(), float(h[-1])


# ---- sensors ---------------------------------------------------------------------------------
def _ramp(u: np.ndarray, a: float, b: float) -> np.ndarray:
    return a + (b - a) * u


def _walker_sensors(kind: np.ndarray, u: np.ndarray, turn: np.ndarray, ap_names: np.ndarray,
                    prof: UserProfile, dt: float, rng: np.random.Generator) -> np.ndarray:
    """IRt, IRw (V), LSG, RSG (kg) per frame (n, 4), after Figure 3.7's behaviours.

    - walking (junction / go-straight APs): both IRs high and steady (the user behind the
      walker; IRw with a gait oscillation), both handles loaded ~4 kg, the difference following
      the turn rate (pushing the right handle turns left);
    - turn left / right: a sustained load difference (RSG > LSG to turn left);
    - stand up / sit down: a load peak of ~15 kg on both handles, IRs rising / falling;
    - recall / go away: nobody on the handles (0 kg), IRs rising / falling as the walker comes
      in / drives off; general assistive navigation: lighter loads, alternating steering.
    """
    n = kind.size
    out = np.zeros((n, 4))
    gait = np.sin(2 * np.pi * 0.9 * np.arange(n) * dt + rng.uniform(0, 2 * np.pi))
    peak = np.sin(np.pi * u)
    steer = np.clip(turn, -1.5, 1.5) * 2.0
    for k, (irt, irw, lsg, rsg) in {
        "walk": (np.full(n, 1.8), 1.2 + 0.15 * gait, 4.0 - steer, 4.0 + steer),
        "gan": (np.full(n, 1.6), 1.1 + 0.1 * gait, 2.5 - steer, 2.5 + steer),
        "SU": (_ramp(u, 1.0, 1.8), _ramp(u, 0.6, 1.2), 3.0 + 15.0 * peak, 3.0 + 15.0 * peak),
        "SD": (_ramp(u, 1.8, 1.0), _ramp(u, 1.2, 0.6), 3.0 + 15.0 * peak, 3.0 + 15.0 * peak),
        "RW": (_ramp(u, 0.2, 1.0), _ramp(u, 0.1, 0.6), np.zeros(n), np.zeros(n)),
        "WGA": (_ramp(u, 1.0, 0.2), _ramp(u, 0.6, 0.1), np.zeros(n), np.zeros(n)),
    }.items():
        m = kind == k
        out[m] = np.stack([irt, irw, lsg, rsg], axis=1)[m]
    for side, sgn in (("TL", 1.0), ("TR", -1.0)):
        m = (kind == "turn") & (ap_names == side)
        out[m] = np.array([1.8, 1.2, 4.0 - 3.0 * sgn, 4.0 + 3.0 * sgn])
    base_sd = np.array([0.08, 0.08, 0.6, 0.6]) * prof.noise_scale
    return out * prof.gains[:4] + rng.normal(0.0, 1.0, (n, 4)) * base_sd


def _joystick(kind: np.ndarray, u: np.ndarray, turn: np.ndarray, ap_names: np.ndarray,
              prof: UserProfile, dt: float, rng: np.random.Generator) -> np.ndarray:
    """JYx (lateral, + right), JYy (forward), per frame (n, 2), in [-1, 1]."""
    n = kind.size
    out = np.zeros((n, 2))
    out[kind == "walk"] = [0.0, 0.8]
    m = kind == "gan"
    out[m, 0] = np.clip(-0.4 * turn[m], -0.8, 0.8)
    out[m, 1] = 0.4
    out[(kind == "turn") & (ap_names == "TL")] = [-0.7, 0.2]
    out[(kind == "turn") & (ap_names == "TR")] = [0.7, 0.2]
    out = out * prof.gains[:2] + rng.normal(0.0, 0.05 * prof.noise_scale, (n, 2))
    return np.clip(out, -1.0, 1.0)


def _observe(day: _Day, sensors: str, prof: UserProfile, mp: TopologicalMap, dt: float,
             rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    kind = np.array(day.kind)
    u = np.array(day.phase)
    turn = np.array(day.turn)
    ap_names = np.array([day.g.aps[j] for j in day.ap])
    pos = np.array(day.pos)
    if sensors == "walker4":
        cont = _walker_sensors(kind, u, turn, ap_names, prof, dt, rng)
    elif sensors == "walker2":
        cont = _walker_sensors(kind, u, turn, ap_names, prof, dt, rng)[:, 2:]
    else:
        cont = _joystick(kind, u, turn, ap_names, prof, dt, rng)
    rf = (np.isin(kind, ["RW", "WGA"]) & (u < _RF_PRESS)).astype(np.float64)
    flip = rng.random(rf.size) < _RF_FLIP
    rf = np.where(flip, 1.0 - rf, rf)
    loc = mp.cell_of(pos + rng.normal(0.0, _LOC_NOISE_M, pos.shape)).astype(np.float64)
    theta = wrap_heading(np.array(day.head) + rng.normal(0.0, _HEADING_NOISE, pos.shape[0]))
    X = np.column_stack([cont, rf, loc, theta])
    return X, pos


# ---- days ------------------------------------------------------------------------------------
def _routes_from(mp: TopologicalMap) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in mp.routes:
        out.setdefault(r["from"], []).append(r)
    return out


def _navigate_junctions(day: _Day, route: dict, mp: TopologicalMap, prof: UserProfile, dt: float,
                        rng: np.random.Generator) -> float:
    """Chapter 3: one AP ``Jnn`` per junction of the route (the last one enters the room)."""
    pts = route["points"]
    head = 0.0
    for i, j in enumerate(route["junctions"]):
        seg = [pts[i], pts[i + 1]] + ([pts[i + 2]] if i == len(route["junctions"]) - 1 else [])
        ps, hs = [], []
        for a, b in zip(seg[:-1], seg[1:]):
            p = _walk(a, b, prof.speed_mps, dt, rng)
            ps.append(p)
            hs.append(np.full(p.shape[0], _heading(a, b)))
        p, hp = np.concatenate(ps), np.unwrap(np.concatenate(hs))
        # the steering at a bend spreads over ~1 s: a box-smoothed turn rate
        w = max(1, int(round(1.0 / dt)))
        rate = np.gradient(hp) / dt if hp.size > 1 else np.zeros(hp.size)
        rate = np.convolve(rate, np.ones(w) / w, mode="same")
        day.add(route["adl"], f"J{j:02d}", "walk", p, hp, rate)
        head = float(hp[-1])
    return head


def _navigate_motion(day: _Day, route: dict, prof: UserProfile, dt: float,
                     rng: np.random.Generator) -> float:
    """Chapter 4: straight segments (GSx by heading) and corners (TL / TR)."""
    names = {0: "GSE", 1: "GSN", 2: "GSW", 3: "GSS"}
    pts = route["points"]
    head = _heading(pts[0], pts[1])
    for i in range(len(pts) - 1):
        a, b = pts[i], pts[i + 1]
        h_new = _heading(a, b)
        if i > 0:
            d = float(np.angle(np.exp(1j * (h_new - head))))
            n = _dur(prof.turn_s, dt, rng)
            hs = head + d * (np.arange(1, n + 1) / n)
            day.add(route["adl"], "TL" if d > 0 else "TR", "turn", np.repeat(a[None], n, axis=0),
                    hs, np.full(n, d / (n * dt)))
        p = _walk(a, b, prof.speed_mps, dt, rng)
        q = int(round(h_new / (np.pi / 2))) % 4
        day.add(route["adl"], names[q], "walk", p, np.full(p.shape[0], h_new))
        head = h_new
    return head


def _simulate_day(setting: str, mp: TopologicalMap, g: Grammar, prof: UserProfile,
                  trips: int, dt: float, rng: np.random.Generator, start: str | int = "BED") -> _Day:
    day = _Day(g)
    by_from = _routes_from(mp)
    head = float(rng.uniform(-np.pi, np.pi))
    first = None
    if isinstance(start, int):  # the first trip: route number ``start`` of the map, from its origin
        first = mp.routes[start % len(mp.routes)]
        here = str(first["from"])
    else:
        here = start
    walker = setting != "wheelchair-motion"
    for trip in range(trips):
        options = by_from.get(here, [])
        if not options:
            break
        route = first if trip == 0 and first is not None else options[int(rng.integers(len(options)))]
        at = np.array(mp.locations[here], dtype=np.float64)
        _static(day, "RW", "RW", "RW", at, head, _dur(8.0, dt, rng))
        if walker:
            _static(day, "SU", "SU", "SU", at, head, _dur(prof.support_s, dt, rng))
        if rng.random() < 0.5:
            at, head = _gan(day, at, head, prof, dt, rng)
        if setting == "walker-map":
            head = _navigate_junctions(day, route, mp, prof, dt, rng)
        else:
            head = _navigate_motion(day, route, prof, dt, rng)
        here = route["to"]
        at = np.array(mp.locations[here], dtype=np.float64)
        if rng.random() < 0.5:
            at, head = _gan(day, at, head, prof, dt, rng)
        if walker:
            _static(day, "SD", "SD", "SD", at, head, _dur(prof.support_s, dt, rng))
        _static(day, "WGA", "WGA", "WGA", at, head, _dur(8.0, dt, rng))
    return day


def _check_counts(n_users: int, n_days: int, trips_per_day: tuple[int, int], rate_hz: float) -> None:
    if int(n_users) < 1 or int(n_days) < 1:
        raise ActivityInputError(f"n_users/n_days: expected >= 1, got {n_users}, {n_days}")
    lo, hi = trips_per_day
    if not 1 <= int(lo) <= int(hi):
        raise ActivityInputError(f"trips_per_day: expected (min, max) with 1 <= min <= max, got {trips_per_day}")
    if not rate_hz > 0:
        raise ActivityInputError(f"rate_hz: expected > 0, got {rate_hz}")


def _corpus(setting: str, n_users: int, n_days: int, trips_per_day: tuple[int, int], rate_hz: float,
            random_state: int | None, start_location: str | None = "BED") -> MobilityCorpus:
    _check_counts(n_users, n_days, trips_per_day, rate_hz)
    seed = 0 if random_state is None else int(random_state)
    g = load_mobility_grammar(setting)
    mp = load_map("home-junctions" if setting == "walker-map" else "home-motion")
    if start_location is not None and start_location not in mp.locations:
        raise ActivityInputError(f"start_location: expected None or one of {sorted(mp.locations)}, "
                                 f"got {start_location!r}")
    if setting == "walker-map":
        sensors, names = "walker4", ("IRt", "IRw", "LSG", "RSG")
    elif setting == "walker-motion":
        sensors, names = "walker2", ("LSG", "RSG")
    else:
        sensors, names = "joystick", ("JYx", "JYy")
    d = len(names)
    feature_names = (*names, "RF", "LOC", "theta")
    # the thesis's nodes: Chapter 3 the four physical sensors; Chapter 4 two sensors + orientation
    gauss = tuple(range(d)) if setting == "walker-map" else (*range(d), d + 2)
    cats = ((d, 2), (d + 1, mp.n_cells))
    dt = 1.0 / float(rate_hz)
    Xs, P, A, J, L, U, D, profiles = [], [], [], [], [], [], [], []
    for user in range(int(n_users)):
        prof = _profile(seed, setting, user, 4)
        profiles.append(prof)
        for dd in range(int(n_days)):
            rng = np.random.default_rng([seed, _SETTING_ID[setting], user, dd + 1])
            trips = int(rng.integers(trips_per_day[0], trips_per_day[1] + 1))
            # start_location None: day d starts on route (user + d) mod n_routes, every route in turn
            start = (user + dd) if start_location is None else start_location
            day = _simulate_day(setting, mp, g, prof, trips, dt, rng, start)
            X, pos = _observe(day, sensors, prof, mp, dt, rng)
            Xs.append(X)
            P.append(pos)
            A.append(np.array(day.adl, np.int64))
            J.append(np.array(day.ap, np.int64))
            L.append(X.shape[0])
            U.append(user)
            D.append(dd)
    log.info("%s corpus: %d users x %d days, %d frames", setting, n_users, n_days, sum(L))
    return MobilityCorpus(
        setting=setting, grammar_name=setting, X=np.concatenate(Xs), lengths=np.array(L, np.int64),
        adl=np.concatenate(A), ap=np.concatenate(J), users=np.array(U, np.int64),
        days=np.array(D, np.int64), feature_names=feature_names, gaussian_columns=gauss,
        categorical_columns=cats, rate_hz=float(rate_hz), position_m=np.concatenate(P),
        profiles=tuple(profiles))


def make_walker_map_corpus(n_users: int = 3, n_days: int = 4, *, trips_per_day: tuple[int, int] = (3, 5),
                           rate_hz: float = 2.0, random_state: int | None = None,
                           start_location: str | None = "BED") -> MobilityCorpus:
    """Walker ADLs on the 12-junction map (the thesis's Chapter 3), one sequence per user-day.

    Parameters
    ----------
    n_users, n_days : int
        Users (each with its own :class:`~activity.datasets.UserProfile`) and days per user.
    trips_per_day : (int, int)
        Inclusive range of trips per day (a day stops early where no route leaves the room).
    start_location : str or None
        Where each sequence starts (a location of the map; default ``"BED"``: a day starts in the
        bedroom). ``None``: day ``d`` of user ``u`` starts with route ``(u + d) mod n_routes`` of
        the map (from its origin), every route in turn, so that short sequences
        (``trips_per_day=(1, 1)``, ``n_days`` a multiple of the number of routes) visit every
        location of interest from every other location the routes allow, equally often, as the
        thesis's synthetic data (Section 3.7.1).
    rate_hz : float
        Frame rate (Hz).
    random_state : int or None
        Seed (None: 0). The corpus is a pure function of the arguments.

    Returns
    -------
    MobilityCorpus
        Columns ``IRt, IRw, LSG, RSG, RF, LOC, theta``; the grammar ``walker-map``.
    """
    return _corpus("walker-map", n_users, n_days, trips_per_day, rate_hz, random_state, start_location)


def make_motion_primitive_corpus(device: str = "walker", n_users: int = 3, n_days: int = 4, *,
                                 trips_per_day: tuple[int, int] = (3, 5), rate_hz: float = 2.0,
                                 random_state: int | None = None, start_location: str | None = "BED"
                                 ) -> MobilityCorpus:
    """Walker or wheelchair ADLs from motion primitives (the thesis's Chapter 4).

    Parameters
    ----------
    device : {"walker", "wheelchair"}
    n_users, n_days, trips_per_day, rate_hz, random_state, start_location
        As :func:`make_walker_map_corpus`.

    Returns
    -------
    MobilityCorpus
        Columns ``LSG, RSG`` (walker) or ``JYx, JYy`` (wheelchair), then ``RF, LOC, theta``;
        the grammar ``walker-motion`` or ``wheelchair-motion``.
    """
    if device not in ("walker", "wheelchair"):
        raise ActivityInputError(f"device: expected 'walker' or 'wheelchair', got {device!r}")
    return _corpus(f"{device}-motion", n_users, n_days, trips_per_day, rate_hz, random_state, start_location)
