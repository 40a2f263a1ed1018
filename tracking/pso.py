"""Particle swarm optimisation (PSO), vectorised over particles, with box constraints.

This is the optimiser of the model-based hand tracker (Oikonomidis et al., BMVC 2011): a swarm
of ``n_particles`` hypotheses is moved for ``n_generations`` steps with the constriction-factor
update of Clerc and Kennedy (2002),

.. math::

    v \\leftarrow K\\,(v + c_1 r_1 (p - x) + c_2 r_2 (g - x)), \\qquad x \\leftarrow x + v,

where ``p`` is each particle's best position so far, ``g`` the swarm's best, ``r_1, r_2`` uniform
random numbers and ``K = 2 / |2 - \\psi - \\sqrt{\\psi^2 - 4\\psi}|`` with ``\\psi = c_1 + c_2``
(the BMVC 2011 paper uses ``c_1 = 2.8, c_2 = 1.3``).

The objective is called once per generation with the whole swarm, shape (N, D) -> (N,), so that a
batched renderer can evaluate all hypotheses at once. Joint limits enter as box constraints
(positions are clipped into ``[lower, upper]``, the velocity component that pushed a particle out
is zeroed); an optional ``project`` callable re-normalises e.g. quaternion blocks after each step.

Seeding: :func:`pso_minimise` starts one particle exactly at ``x0`` (the previous frame's solution),
one at ``x0 + velocity`` (constant-velocity prediction) when a velocity is given, and spreads the
rest with Gaussian noise of standard deviation ``spread`` (per dimension) around the prediction.
All randomness comes from the ``numpy.random.Generator`` passed in, so runs are reproducible.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

Objective = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PSOConfig:
    """Budget and coefficients of the swarm.

    Parameters
    ----------
    n_particles : int
        Swarm size (hypotheses per generation).
    n_generations : int
        Number of update steps; the objective is evaluated ``n_particles * (n_generations + 1)``
        times (the initial swarm counts as one generation of evaluations).
    cognitive, social : float
        ``c_1`` (pull to the particle's own best) and ``c_2`` (pull to the swarm's best).
    randomise_fraction : float
        Fraction of the particles (the worst ones) re-sampled around the swarm's best every
        ``randomise_every`` generations, as in the FORTH tracker, to fight early convergence.
        0 disables it.
    randomise_every : int
        Period of the re-sampling (generations).
    early_stop_generations : int
        Stop when the swarm's best objective has not improved by more than
        ``early_stop_tol * max(|f|, 1e-12)`` for this many generations in a row (the result is
        still the best position seen). 0 disables early stopping (always ``n_generations``).
    early_stop_tol : float
        Relative improvement below which a generation counts as no improvement.
    """

    n_particles: int = 64
    n_generations: int = 25
    cognitive: float = 2.8
    social: float = 1.3
    randomise_fraction: float = 0.0
    randomise_every: int = 3
    early_stop_generations: int = 0
    early_stop_tol: float = 1e-3

    def __post_init__(self) -> None:
        if int(self.early_stop_generations) < 0 or not (np.isfinite(self.early_stop_tol) and self.early_stop_tol >= 0):
            raise ValueError("PSOConfig: early_stop_generations >= 0 and a finite early_stop_tol >= 0 expected, got "
                             f"{self.early_stop_generations}, {self.early_stop_tol}")
        object.__setattr__(self, "early_stop_generations", int(self.early_stop_generations))
        if int(self.n_particles) < 2:
            raise ValueError(f"PSOConfig.n_particles: expected >= 2, got {self.n_particles}")
        if int(self.n_generations) < 0:
            raise ValueError(f"PSOConfig.n_generations: expected >= 0, got {self.n_generations}")
        if self.cognitive + self.social <= 4.0:
            raise ValueError(
                "PSOConfig: the constriction factor needs cognitive + social > 4, got "
                f"{self.cognitive} + {self.social}"
            )
        if not 0.0 <= self.randomise_fraction < 1.0:
            raise ValueError(
                f"PSOConfig.randomise_fraction: expected in [0, 1), got {self.randomise_fraction}"
            )
        if int(self.randomise_every) < 1:
            raise ValueError(f"PSOConfig.randomise_every: expected >= 1, got {self.randomise_every}")
        object.__setattr__(self, "n_particles", int(self.n_particles))
        object.__setattr__(self, "n_generations", int(self.n_generations))

    @property
    def constriction(self) -> float:
        """Clerc-Kennedy constriction factor ``K``."""
        psi = self.cognitive + self.social
        return 2.0 / abs(2.0 - psi - np.sqrt(psi * psi - 4.0 * psi))

    @property
    def n_evaluations(self) -> int:
        """Objective evaluations per call (particles x (generations + 1))."""
        return self.n_particles * (self.n_generations + 1)

    @classmethod
    def from_budget(cls, budget: str, **kwargs: float) -> PSOConfig:
        """Parse ``"64x25"`` (particles x generations)."""
        try:
            p, g = (int(s) for s in str(budget).lower().split("x"))
        except ValueError as exc:
            raise ValueError(
                f"PSO budget: expected 'PARTICLESxGENERATIONS' like '64x25', got {budget!r}"
            ) from exc
        return cls(n_particles=p, n_generations=g, **kwargs)


@dataclass(frozen=True)
class PSOResult:
    """Outcome of one PSO run.

    Parameters
    ----------
    x : ndarray, shape (D,)
        Best position found.
    f : float
        Objective at ``x``.
    n_evaluations : int
        Objective evaluations used (fewer than the budget after an early stop).
    history : ndarray, shape (generations run + 1,)
        Best objective value after each generation (non-increasing).
    swarm : ndarray, shape (N, D)
        Personal-best positions at the end (useful to seed the next frame).
    """

    x: np.ndarray
    f: float
    n_evaluations: int
    history: np.ndarray
    swarm: np.ndarray


def _check_box(lower: np.ndarray, upper: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.broadcast_to(np.asarray(lower, dtype=np.float64), (d,)).copy()
    hi = np.broadcast_to(np.asarray(upper, dtype=np.float64), (d,)).copy()
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
        raise ValueError("PSO bounds: expected lower <= upper (no NaN) in every dimension")
    return lo, hi


def pso_minimise(
    objective: Objective,
    x0: np.ndarray,
    spread: np.ndarray | float,
    config: PSOConfig,
    rng: np.random.Generator,
    *,
    lower: np.ndarray | float = -np.inf,
    upper: np.ndarray | float = np.inf,
    velocity: np.ndarray | None = None,
    project: Callable[[np.ndarray], np.ndarray] | None = None,
    extra_seeds: np.ndarray | None = None,
) -> PSOResult:
    """Minimise a batched objective with a seeded, box-constrained particle swarm.

    Parameters
    ----------
    objective : callable
        ``f(X (N, D)) -> (N,)``; lower is better. Non-finite values count as ``+inf``.
    x0 : ndarray, shape (D,)
        Seed (e.g. the previous frame's solution). One particle starts exactly here.
    spread : float or ndarray, shape (D,)
        Standard deviation of the initial swarm around the prediction, per dimension; also
        bounds the velocity (``|v| <= 2 * spread`` per step, keeping the swarm in the region).
    config : PSOConfig
        Budget and coefficients.
    rng : numpy.random.Generator
        Source of all randomness.
    lower, upper : float or ndarray, shape (D,)
        Box constraints (e.g. joint limits; ``+-inf`` for unbounded dimensions).
    velocity : ndarray, shape (D,), optional
        Motion of the solution over the last frame; the swarm is centred on ``x0 + velocity``
        and one particle is placed there.
    project : callable, optional
        ``g(X (N, D)) -> (N, D)`` applied after every move (e.g. unit-quaternion normalisation).
    extra_seeds : ndarray, shape (k, D), optional
        Further hypotheses placed verbatim in the initial swarm (e.g. re-initialisation poses).

    Returns
    -------
    PSOResult
    """
    x0 = np.asarray(x0, dtype=np.float64)
    if x0.ndim != 1 or not np.all(np.isfinite(x0)):
        raise ValueError(f"pso_minimise: x0 must be a finite vector, got shape {x0.shape}")
    d = x0.size
    n = config.n_particles
    sd = np.broadcast_to(np.asarray(spread, dtype=np.float64), (d,)).copy()
    if np.any(sd < 0) or not np.all(np.isfinite(sd)):
        raise ValueError("pso_minimise: spread must be finite and >= 0")
    lo, hi = _check_box(lower, upper, d)
    proj = project if project is not None else (lambda X: X)

    def clip(X: np.ndarray) -> np.ndarray:
        return proj(np.clip(X, lo, hi))

    centre = x0 if velocity is None else x0 + np.asarray(velocity, dtype=np.float64)
    X = centre + rng.standard_normal((n, d)) * sd
    X[0] = x0
    k = 1
    if velocity is not None:
        X[1] = centre
        k = 2
    if extra_seeds is not None:
        seeds = np.atleast_2d(np.asarray(extra_seeds, dtype=np.float64))
        if seeds.shape[1] != d:
            raise ValueError(f"pso_minimise: extra_seeds must have {d} columns, got {seeds.shape}")
        m = min(len(seeds), n - k)
        X[k:k + m] = seeds[:m]
    X = clip(X)
    vmax = 2.0 * sd
    V = rng.uniform(-1.0, 1.0, (n, d)) * sd * 0.1

    def evaluate(X: np.ndarray) -> np.ndarray:
        f = np.asarray(objective(X), dtype=np.float64).reshape(-1)
        if f.shape != (len(X),):
            raise ValueError(f"PSO objective: expected {len(X)} values, got shape {f.shape}")
        return np.where(np.isfinite(f), f, np.inf)

    f = evaluate(X)
    P, fP = X.copy(), f.copy()
    g = int(np.argmin(fP))
    history = [fP[g]]
    K = config.constriction
    c1, c2 = config.cognitive, config.social
    n_re = int(round(config.randomise_fraction * n))
    stall, n_gen = 0, 0
    for gen in range(config.n_generations):
        if config.early_stop_generations and stall >= config.early_stop_generations:
            break
        n_gen += 1
        r1 = rng.random((n, d))
        r2 = rng.random((n, d))
        V = K * (V + c1 * r1 * (P - X) + c2 * r2 * (P[g] - X))
        V = np.clip(V, -vmax, vmax)
        Xn = clip(X + V)
        V = Xn - X  # velocity that was actually taken (zero where a bound stopped it)
        X = Xn
        if n_re and (gen + 1) % config.randomise_every == 0:
            worst = np.argsort(fP)[-n_re:]
            worst = worst[worst != g]
            X[worst] = clip(P[g] + rng.standard_normal((len(worst), d)) * sd * 0.5)
            V[worst] = 0.0
        f = evaluate(X)
        better = f < fP
        P[better] = X[better]
        fP[better] = f[better]
        g = int(np.argmin(fP))
        gained = history[-1] - fP[g]
        stall = 0 if gained > config.early_stop_tol * max(abs(float(fP[g])), 1e-12) else stall + 1
        history.append(fP[g])
    return PSOResult(
        x=P[g].copy(), f=float(fP[g]), n_evaluations=n * (n_gen + 1),
        history=np.asarray(history), swarm=P,
    )
