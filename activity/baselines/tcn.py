"""A multi-stage temporal convolutional network (MS-TCN) on feature sequences, with torch.

The field's current answer to frame labelling (Farha and Gall, "MS-TCN: Multi-Stage Temporal
Convolutional Network for Action Segmentation", CVPR 2019), small enough to train on the CPU in
minutes, in three forms:

:class:`TCNModel`
    A baseline with the shared surface of :class:`~activity.baselines.ActivityModel`: one network
    with two heads (per-frame ADL and AP posteriors); an acausal network for ``"smooth"`` and
    ``"viterbi"`` (the per-frame argmax of the acausal posteriors) and a causal one for
    ``"filter"`` (online: the output at frame t depends on frames <= t only).
:class:`TCNFrameClassifier`
    A scikit-learn-style per-frame classifier of one label level over sequences
    (``fit(X, y, lengths=...)``, ``predict_proba(X, lengths=...)``, ``classes_``,
    ``uses_lengths = True``), the per-frame posterior of an HHMM/TCN hybrid.
:class:`HybridHHMMTCN`
    That hybrid: :class:`~activity.baselines.hybrid.HybridHHMM` with ``classifier="tcn"``, the
    HHMM on the TCN's scaled likelihoods ``P(AP | x) / P(AP)``
    (:class:`~activity.emissions.ScaledLikelihoodNode`, as :class:`HybridHHMMSVM` does with the SVM).

Network
-------
``MultiStageTCN`` (built by :func:`build_network`): per-frame standardisation of the features
(training mean and standard deviation, buffers of the network), NaN replaced by 0 and one
missing-indicator channel per feature column appended (so the input has ``2 D`` channels); then
``n_stages`` stages, each a 1x1 convolution, ``n_layers`` dilated residual layers (dilation
``2**l``, kernel 3, ReLU, 1x1 convolution, dropout, residual connection) and a 1x1 output
convolution. Stage 1 reads the features; stage s > 1 reads the softmax of stage s - 1 (per head).
Causal layers pad ``2 d`` frames on the left only; acausal ones ``d`` on each side. Positions
past the end of a sequence in a padded batch are zeroed after every layer, so a batch gives the
same result as the sequences one by one. Receptive field of one stage: ``2**(n_layers + 1) - 1``
frames (acausal: centred; causal: the past).

Loss (per stage, per head, summed): cross-entropy on the labelled frames (label -1 ignored) plus
``smoothing_weight`` times the truncated mean squared error of consecutive log-probabilities
(:func:`smoothing_loss`, ``tau = 4``, weight 0.15 as in the paper).

Determinism
-----------
Training and prediction run under :func:`torch_session`: ``torch.manual_seed(random_state)``
inside ``torch.random.fork_rng`` (the caller's global generator is left as it was),
``torch.use_deterministic_algorithms(True)`` and ``torch.set_num_threads(n_threads)`` (1 by
default), restored afterwards. Two fits with the same seed on the same machine give identical
parameters and predictions. Networks compute in float32; probabilities are returned as float64
(softmax of the float32 logits computed in float64, rows sum to 1).

torch is imported only when a network is built or used: importing this module (and
:mod:`activity`) does not import torch. The network classes (``MultiStageTCN``,
``SingleStageTCN``, ``DilatedResidualLayer``) are attributes of this module, defined on first
access. Each carries ``init_kwargs`` (JSON-able constructor arguments), so
``type(net)(**net.init_kwargs)`` plus ``load_state_dict`` rebuilds it; every fitted model here
keeps its state in plain attributes (numpy arrays, floats, these networks).

Conventions
-----------
``X`` (n_frames, n_features) float, many sequences stacked, split by ``lengths``; NaN = missing.
Labels are int indices, -1 = unlabelled. Time runs along frames; the network needs no frame
rate, but its receptive field is in frames.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin

from activity.baselines.base import ActivityModel, check_inputs
from activity.baselines.calibration import CalibratedClassifier
from activity.baselines.config import BaselineConfig, FeatureLayout
from activity.baselines.hybrid import HybridHHMM
from activity.grammar import Grammar
from activity.types import ActivityInputError, NotFittedError

if TYPE_CHECKING:
    import torch

log = logging.getLogger(__name__)

#: the torch network classes of this module (defined on first access, see the module docstring)
NETWORK_CLASSES = ("DilatedResidualLayer", "SingleStageTCN", "MultiStageTCN")


@dataclass(frozen=True)
class TCNConfig:
    """Hyper-parameters of the MS-TCN (frozen; the defaults train in well under a minute per
    network on the thesis-size synthetic corpus, one CPU thread).

    Parameters
    ----------
    n_stages : stages (the paper: 4).
    n_layers : dilated residual layers per stage, dilations ``1, 2, ..., 2**(n_layers - 1)``
        (the paper: 10).
    n_channels : feature maps per layer (the paper: 64).
    dropout : dropout probability after each layer (training only; the paper: 0.5).
    epochs : passes over the training sequences.
    batch_size : sequences per optimiser step (zero-padded, masked).
    learning_rate, weight_decay : Adam's step size and L2 penalty.
    tau : truncation of the smoothing loss, in log-probability units (the paper: 4).
    smoothing_weight : weight of the smoothing loss (lambda; the paper: 0.15).
    n_threads : ``torch.set_num_threads`` while training and predicting (None: leave as is).
    """

    n_stages: int = 3
    n_layers: int = 9
    n_channels: int = 32
    dropout: float = 0.3
    epochs: int = 40
    batch_size: int = 4
    learning_rate: float = 2e-3
    weight_decay: float = 1e-4
    tau: float = 4.0
    smoothing_weight: float = 0.15
    n_threads: int | None = 1

    def __post_init__(self) -> None:
        ints = {nm: getattr(self, nm) for nm in ("n_stages", "n_layers", "n_channels", "epochs", "batch_size")}
        bad = {nm: v for nm, v in ints.items() if int(v) != v or v < 1}
        if bad:
            raise ActivityInputError(f"TCNConfig: expected positive integers, got {bad}")
        if not 0.0 <= self.dropout < 1.0:
            raise ActivityInputError(f"TCNConfig.dropout: expected 0 <= dropout < 1, got {self.dropout}")
        if not (self.learning_rate > 0 and self.weight_decay >= 0 and self.tau > 0 and self.smoothing_weight >= 0):
            raise ActivityInputError(
                f"TCNConfig: expected learning_rate > 0, weight_decay >= 0, tau > 0, smoothing_weight >= 0, "
                f"got {self.learning_rate}, {self.weight_decay}, {self.tau}, {self.smoothing_weight}")
        if self.n_threads is not None and self.n_threads < 1:
            raise ActivityInputError(f"TCNConfig.n_threads: expected None or >= 1, got {self.n_threads}")


# ---- torch, lazily ------------------------------------------------------------------------------

def _torch() -> Any:
    import torch

    return torch


@contextmanager
def torch_session(seed: int, n_threads: int | None = 1) -> Iterator[Any]:
    """Seeded, deterministic torch for the duration of a ``with`` block; yields the torch module.

    Sets ``torch.manual_seed(seed)`` inside ``torch.random.fork_rng`` (the global CPU generator
    is restored on exit), ``torch.use_deterministic_algorithms(True)`` and
    ``torch.set_num_threads(n_threads)``; restores the previous settings on exit.
    """
    torch = _torch()
    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    try:
        if n_threads is not None:
            torch.set_num_threads(int(n_threads))
        torch.use_deterministic_algorithms(True)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            yield torch
    finally:
        torch.use_deterministic_algorithms(prev_det)
        torch.set_num_threads(prev_threads)


def _define_networks() -> None:
    """Define the network classes (needs torch) as attributes of this module, once."""
    if "MultiStageTCN" in globals():
        return
    torch = _torch()
    from torch import nn
    from torch.nn import functional as F  # noqa: N812

    class DilatedResidualLayer(nn.Module):
        """``x + dropout(conv1x1(relu(dilated_conv3(x))))``, zeroed past the end (``mask``)."""

        def __init__(self, n_channels: int, dilation: int, causal: bool, dropout: float) -> None:
            super().__init__()
            self.init_kwargs = {"n_channels": int(n_channels), "dilation": int(dilation),
                                "causal": bool(causal), "dropout": float(dropout)}
            self.padding = (2 * dilation, 0) if causal else (dilation, dilation)
            self.conv_dilated = nn.Conv1d(n_channels, n_channels, 3, dilation=dilation)
            self.conv_1x1 = nn.Conv1d(n_channels, n_channels, 1)
            self.dropout = nn.Dropout(dropout)

        def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
            out = F.relu(self.conv_dilated(F.pad(x, self.padding)))
            out = self.dropout(self.conv_1x1(out))
            return (x + out) * mask

    class SingleStageTCN(nn.Module):
        """One stage: 1x1 convolution in, dilated residual layers, 1x1 convolution to logits."""

        def __init__(self, n_inputs: int, n_channels: int, n_outputs: int, n_layers: int,
                     causal: bool, dropout: float) -> None:
            super().__init__()
            self.init_kwargs = {"n_inputs": int(n_inputs), "n_channels": int(n_channels),
                                "n_outputs": int(n_outputs), "n_layers": int(n_layers),
                                "causal": bool(causal), "dropout": float(dropout)}
            self.conv_in = nn.Conv1d(n_inputs, n_channels, 1)
            self.layers = nn.ModuleList(
                DilatedResidualLayer(n_channels, 2 ** i, causal, dropout) for i in range(n_layers))
            self.conv_out = nn.Conv1d(n_channels, n_outputs, 1)

        def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
            out = self.conv_in(x) * mask
            for layer in self.layers:
                out = layer(out, mask)
            return self.conv_out(out) * mask

    class MultiStageTCN(nn.Module):
        """The MS-TCN with standardisation, missing indicators and one softmax head per entry of
        ``head_sizes`` (see :mod:`activity.baselines.tcn`).

        ``forward(x, mask)``: ``x`` float32 (B, T, D) raw features (NaN = missing), ``mask``
        bool (B, T) (False past the end of a sequence); returns the logits of every stage,
        a list of ``n_stages`` tensors (B, sum(head_sizes), T).
        """

        def __init__(self, n_features: int, head_sizes: list[int], n_stages: int, n_layers: int,
                     n_channels: int, causal: bool, dropout: float) -> None:
            super().__init__()
            heads = [int(h) for h in head_sizes]
            if n_features < 1 or not heads or min(heads) < 1:
                raise ActivityInputError(
                    f"MultiStageTCN: expected n_features >= 1 and head sizes >= 1, got {n_features}, {heads}")
            self.init_kwargs = {"n_features": int(n_features), "head_sizes": heads,
                                "n_stages": int(n_stages), "n_layers": int(n_layers),
                                "n_channels": int(n_channels), "causal": bool(causal),
                                "dropout": float(dropout)}
            self.head_sizes = tuple(heads)
            self.causal = bool(causal)
            self.register_buffer("feature_mean", torch.zeros(n_features))
            self.register_buffer("feature_scale", torch.ones(n_features))
            n_out = sum(heads)
            self.stages = nn.ModuleList(
                SingleStageTCN(2 * n_features if s == 0 else n_out, n_channels, n_out, n_layers, causal, dropout)
                for s in range(n_stages))

        def set_standardisation(self, mean: np.ndarray, scale: np.ndarray) -> None:
            """Set the per-feature mean and scale (float arrays (D,)) the input is standardised by."""
            with torch.no_grad():
                self.feature_mean.copy_(torch.as_tensor(np.asarray(mean, np.float32)))
                self.feature_scale.copy_(torch.as_tensor(np.asarray(scale, np.float32)))

        def head_softmax(self, logits: torch.Tensor) -> torch.Tensor:
            """Softmax of each head's channels of ``logits`` (B, C, T), concatenated."""
            return torch.cat([F.softmax(p, dim=1) for p in torch.split(logits, self.head_sizes, dim=1)], dim=1)

        def forward(self, x: torch.Tensor, mask: torch.Tensor) -> list[torch.Tensor]:
            miss = torch.isnan(x)
            z = torch.where(miss, torch.zeros_like(x), (x - self.feature_mean) / self.feature_scale)
            inp = torch.cat([z, miss.to(x.dtype)], dim=2).transpose(1, 2)
            m = mask[:, None, :].to(x.dtype)
            inp = inp * m
            out = []
            for stage in self.stages:
                logits = stage(inp, m)
                out.append(logits)
                inp = self.head_softmax(logits) * m
            return out

    for cls in (DilatedResidualLayer, SingleStageTCN, MultiStageTCN):
        cls.__module__ = __name__
        cls.__qualname__ = cls.__name__
        globals()[cls.__name__] = cls


def __getattr__(name: str) -> Any:
    if name in NETWORK_CLASSES:
        _define_networks()
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def build_network(n_features: int, head_sizes: Sequence[int], config: TCNConfig, causal: bool) -> Any:
    """A new ``MultiStageTCN`` (random weights from torch's current generator)."""
    _define_networks()
    return globals()["MultiStageTCN"](
        n_features=int(n_features), head_sizes=[int(h) for h in head_sizes], n_stages=config.n_stages,
        n_layers=config.n_layers, n_channels=config.n_channels, causal=bool(causal), dropout=config.dropout)


# ---- loss ---------------------------------------------------------------------------------------

def smoothing_loss(logits: torch.Tensor, mask: torch.Tensor, tau: float = 4.0) -> torch.Tensor:
    """The truncated smoothing loss of MS-TCN (Farha and Gall 2019, eq. 2-4).

    ``mean over (b, t, c) of min(Delta**2, tau**2)``, ``Delta = log p[b, c, t] - log p[b, c, t-1]``
    with ``log p = log_softmax(logits, dim=1)``, over the pairs of consecutive frames that are
    both inside a sequence (``mask[b, t] and mask[b, t - 1]``), every class counted. The previous
    frame's log-probability is detached (no gradient), as in the paper's implementation.

    Parameters
    ----------
    logits : float tensor, shape (B, C, T)
    mask : bool tensor, shape (B, T)
    tau : truncation threshold (log-probability units).

    Returns
    -------
    scalar tensor (0 when there is no pair).
    """
    torch = _torch()
    lp = torch.nn.functional.log_softmax(logits, dim=1)
    d2 = torch.clamp((lp[:, :, 1:] - lp.detach()[:, :, :-1]) ** 2, max=float(tau) ** 2)
    pair = (mask[:, 1:] & mask[:, :-1])[:, None, :].to(d2.dtype)
    n = pair.sum() * logits.shape[1]
    return (d2 * pair).sum() / torch.clamp(n, min=1.0)


def tcn_loss(stage_logits: list[torch.Tensor], targets: list[torch.Tensor], mask: torch.Tensor,
             head_sizes: Sequence[int], tau: float, smoothing_weight: float) -> torch.Tensor:
    """Sum over stages and heads of cross-entropy (labels -1 ignored) + weight * smoothing loss.

    ``targets``: one int64 tensor (B, T) per head. A head without labelled frames in the batch
    contributes only its smoothing term.
    """
    torch = _torch()
    total = torch.zeros((), dtype=stage_logits[0].dtype)
    for logits in stage_logits:
        for p, y in zip(torch.split(logits, list(head_sizes), dim=1), targets):
            if bool((y >= 0).any()):
                total = total + torch.nn.functional.cross_entropy(p, y, ignore_index=-1)
            total = total + smoothing_weight * smoothing_loss(p, mask, tau)
    return total


# ---- training and prediction --------------------------------------------------------------------

def _split(X: np.ndarray, lengths: np.ndarray) -> list[np.ndarray]:
    return np.split(X, np.cumsum(lengths)[:-1])


def _standardisation(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-column mean and standard deviation of the finite entries (0 and 1 where undefined)."""
    ok = np.isfinite(X)
    n = ok.sum(axis=0)
    Z = np.where(ok, X, 0.0)
    mean = np.where(n > 0, Z.sum(axis=0) / np.maximum(n, 1), 0.0)
    var = np.where(ok, (X - mean) ** 2, 0.0).sum(axis=0) / np.maximum(n, 1)
    scale = np.sqrt(var)
    return mean, np.where(scale > 1e-8, scale, 1.0)


def _batch(torch: Any, xs: list[np.ndarray], ys: list[list[np.ndarray]], idx: Sequence[int]
           ) -> tuple[Any, Any, list[Any]]:
    T = max(xs[i].shape[0] for i in idx)
    D = xs[idx[0]].shape[1]
    xb = np.zeros((len(idx), T, D), np.float32)
    mb = np.zeros((len(idx), T), bool)
    yb = [np.full((len(idx), T), -1, np.int64) for _ in ys]
    for j, i in enumerate(idx):
        n = xs[i].shape[0]
        xb[j, :n], mb[j, :n] = xs[i], True
        for h, y in enumerate(ys):
            yb[h][j, :n] = y[i]
    return torch.from_numpy(xb), torch.from_numpy(mb), [torch.from_numpy(y) for y in yb]


def train_network(X: np.ndarray, lengths: np.ndarray, targets: Sequence[np.ndarray],
                  head_sizes: Sequence[int], config: TCNConfig, causal: bool, seed: int
                  ) -> tuple[Any, np.ndarray]:
    """Build and train a ``MultiStageTCN`` on stacked sequences.

    Parameters
    ----------
    X : float ndarray, shape (n, D), NaN = missing.
    lengths : int ndarray, shape (S,)
    targets : one int ndarray (n,) per head, values in ``[-1, head_sizes[h])`` (-1 = unlabelled).
    head_sizes, config, causal, seed : see :class:`TCNConfig` and :func:`torch_session`.

    Returns
    -------
    net : the trained network (eval mode).
    loss : float ndarray, shape (epochs,): mean training loss per epoch.
    """
    xs = [x.astype(np.float32) for x in _split(X, lengths)]
    ys = [_split(np.asarray(y, np.int64), lengths) for y in targets]
    mean, scale = _standardisation(X)
    history = np.zeros(config.epochs)
    with torch_session(seed, config.n_threads) as torch:
        net = build_network(X.shape[1], head_sizes, config, causal)
        net.set_standardisation(mean, scale)
        opt = torch.optim.Adam(net.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay,
                               foreach=True)
        net.train()
        S = len(xs)
        for epoch in range(config.epochs):
            order = torch.randperm(S).tolist()
            total = 0.0
            for b in range(0, S, config.batch_size):
                xb, mb, yb = _batch(torch, xs, ys, order[b:b + config.batch_size])
                loss = tcn_loss(net(xb, mb), yb, mb, net.head_sizes, config.tau, config.smoothing_weight)
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach())
            history[epoch] = total / -(-S // config.batch_size)
        net.eval()
    if not np.isfinite(history).all():
        raise ActivityInputError(f"TCN training diverged: loss per epoch {history.tolist()}")
    return net, history


def network_log_proba(net: Any, X: np.ndarray, lengths: np.ndarray, n_threads: int | None = 1
                      ) -> list[np.ndarray]:
    """Per-frame log-posteriors of the last stage, one float64 array (n, head_size) per head.

    Each sequence is run on its own (no padding), so the output of a sequence does not depend on
    the other sequences.
    """
    out: list[list[np.ndarray]] = [[] for _ in net.head_sizes]
    with torch_session(0, n_threads) as torch:
        net.eval()
        with torch.no_grad():
            for x in _split(X, lengths):
                xb = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))[None]
                logits = net(xb, torch.ones(xb.shape[:2], dtype=torch.bool))[-1][0].numpy().astype(np.float64)
                start = 0
                for h, k in enumerate(net.head_sizes):
                    z = logits[start:start + k].T
                    start += k
                    z = z - z.max(axis=1, keepdims=True)
                    out[h].append(z - np.log(np.exp(z).sum(axis=1, keepdims=True)))
    return [np.concatenate(o) for o in out]


# ---- the models ---------------------------------------------------------------------------------

class TCNModel(ActivityModel):
    """MS-TCN baseline with the shared surface, both levels (see :mod:`activity.baselines.tcn`).

    ``algorithm="smooth"``: posteriors of the acausal network ``net_``; ``"viterbi"``: their
    per-frame argmax (no path constraint); ``"filter"``: posteriors of the causal network
    ``net_causal_`` (online). The grammar gives the label sets (K ADLs, M APs); the networks do
    not enforce its (ADL, AP) combinations.

    Parameters
    ----------
    grammar, config, layout, random_state : as :class:`~activity.baselines.ActivityModel`
        (``config`` and ``layout`` are unused: the network sees every column); ``random_state``
        seeds torch (None: a random seed, drawn once at ``fit``).
    tcn : :class:`TCNConfig`.
    causal : also train the causal network (needed for ``"filter"``).

    Attributes
    ----------
    net_, net_causal_ : fitted ``MultiStageTCN`` networks (``net_causal_`` None without ``causal``).
    loss_, loss_causal_ : float ndarray (epochs,), training loss per epoch.
    seed_ : int, the torch seed used.
    fit_s_ : float, training time in seconds.
    """

    name = "tcn"

    def __init__(self, grammar: Grammar | None = None, config: BaselineConfig | None = None,
                 layout: FeatureLayout | None = None, random_state: int | None = 0,
                 tcn: TCNConfig | None = None, causal: bool = True) -> None:
        super().__init__(grammar, config, layout, random_state)
        self.tcn = tcn or TCNConfig()
        self.causal = bool(causal)

    def fit(self, X: np.ndarray, lengths: Sequence[int] | None,
            labels: tuple[np.ndarray, np.ndarray]) -> TCNModel:
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        t0 = time.perf_counter()
        self.seed_ = _seed(self.random_state)
        heads = (self.grammar.n_adls, self.grammar.n_aps)
        self.net_, self.loss_ = train_network(X, lengths, (adl, ap), heads, self.tcn, False, self.seed_)
        self.net_causal_, self.loss_causal_ = None, np.zeros(0)
        if self.causal:
            self.net_causal_, self.loss_causal_ = train_network(X, lengths, (adl, ap), heads, self.tcn, True,
                                                                self.seed_)
        self.fit_s_ = time.perf_counter() - t0
        log.info("tcn: trained on %d frames in %.1f s (final loss %.3f)", X.shape[0], self.fit_s_,
                 self.loss_[-1])
        return self

    def _net(self, algorithm: str) -> Any:
        if algorithm != "filter":
            return self.net_
        if self.net_causal_ is None:
            raise ActivityInputError("algorithm 'filter': expected a TCNModel fitted with causal=True")
        return self.net_causal_

    def predict_log_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                          algorithm: str = "smooth") -> tuple[np.ndarray, np.ndarray]:
        """``(log P_adl (n, K), log P_ap (n, M))``, acausal (``"smooth"``) or causal (``"filter"``)."""
        self._check_algorithm(algorithm, ("smooth", "filter"))
        X, lengths = self._prepare_predict(X, lengths)
        la, lp = network_log_proba(self._net(algorithm), X, lengths, self.tcn.n_threads)
        return la, lp

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                      algorithm: str = "smooth") -> tuple[np.ndarray, np.ndarray]:
        la, lp = self.predict_log_proba(X, lengths, algorithm)
        return np.exp(la), np.exp(lp)

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                algorithm: str = "viterbi") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm)
        la, lp = self.predict_log_proba(X, lengths, "filter" if algorithm == "filter" else "smooth")
        return np.argmax(la, axis=1).astype(np.int64), np.argmax(lp, axis=1).astype(np.int64)


def _seed(random_state: int | None) -> int:
    if random_state is None:
        return int(np.random.default_rng().integers(2**31 - 1))
    return int(random_state)


class TCNFrameClassifier(ClassifierMixin, BaseEstimator):
    """Per-frame classifier of one label level over sequences, scikit-learn style, with an MS-TCN.

    ``fit(X, y, lengths=...)`` and ``predict_proba(X, lengths=...)`` take stacked sequences
    (``lengths=None``: one sequence); ``uses_lengths = True`` tells callers to pass ``lengths``.
    Labels below 0 mean "unlabelled" (no loss on that frame; the frame is still input context);
    ``classes_`` are the sorted labels >= 0 seen in ``fit``, the columns of ``predict_proba``.
    A scikit-learn estimator (``get_params``, ``clone``); ``score(X, y)`` treats ``X`` as one
    sequence.

    Parameters
    ----------
    causal : a causal network (the output at frame t depends on frames <= t only).
    config : :class:`TCNConfig`.
    random_state : torch seed (None: random, drawn at ``fit``).

    Attributes
    ----------
    classes_ : ndarray (n_classes,)
    n_features_in_ : int
    net_ : the fitted ``MultiStageTCN`` (one head of ``n_classes`` outputs).
    loss_ : float ndarray (epochs,)
    """

    uses_lengths = True

    def __init__(self, causal: bool = False, config: TCNConfig | None = None, random_state: int | None = 0) -> None:
        self.causal = causal
        self.config = config
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: np.ndarray, lengths: Sequence[int] | None = None) -> TCNFrameClassifier:
        X, lengths = check_inputs(X, lengths)
        y = np.asarray(y)
        if y.shape != (X.shape[0],) or not np.issubdtype(y.dtype, np.integer):
            raise ActivityInputError(f"y: expected an int array of shape ({X.shape[0]},), got {y.dtype} {y.shape}")
        self.classes_ = np.unique(y[y >= 0])
        if self.classes_.size == 0:
            raise ActivityInputError("y: expected some labels >= 0, got none")
        idx = np.where(y >= 0, np.searchsorted(self.classes_, y), -1)
        cfg = self.config or TCNConfig()
        self.n_features_in_ = int(X.shape[1])
        self.net_, self.loss_ = train_network(X, lengths, (idx,), (self.classes_.size,), cfg, bool(self.causal),
                                              _seed(self.random_state))
        return self

    def predict_log_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None) -> np.ndarray:
        """Log-posteriors, float64 (n, n_classes) in the order of ``classes_``."""
        if not hasattr(self, "net_"):
            raise NotFittedError("TCNFrameClassifier: call fit before predict")
        X, lengths = check_inputs(X, lengths, self.n_features_in_)
        return network_log_proba(self.net_, X, lengths, (self.config or TCNConfig()).n_threads)[0]

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None) -> np.ndarray:
        """Posteriors, float64 (n, n_classes) in the order of ``classes_``; rows sum to 1."""
        return np.exp(self.predict_log_proba(X, lengths))

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None) -> np.ndarray:
        """The most probable class per frame, (n,)."""
        return self.classes_[np.argmax(self.predict_log_proba(X, lengths), axis=1)]


class HybridHHMMTCN(HybridHHMM):
    """HHMM on an MS-TCN's scaled likelihoods ``P(AP | x) / P(AP)``: :class:`HybridHHMM` with
    ``classifier="tcn"`` (model name ``hybrid_tcn``).

    Two :class:`TCNFrameClassifier` of the AP: acausal (``classifier_``, for ``"viterbi"`` and
    ``"smooth"``) and causal (``online_classifier_``, for ``"filter"``, so the online estimate
    stays causal). The HHMM (``model_``) is the hybrid's: :class:`ScaledLikelihoodNode` with the
    Laplace-smoothed AP frequencies of the training set as prior, plus the object node.

    Parameters
    ----------
    tcn : :class:`TCNConfig`.
    emission_weight : weight on the scaled log-likelihood (:class:`WeightedNode`); a float
        (default 1, fixed) or ``"cv"`` (chosen on grouped folds).
    calibrate : as :class:`HybridHHMM`; default False (the network's own probabilities, one fit
        per network; calibrating costs ``cv_folds`` more fits of each network).

    Notes
    -----
    Files saved before this class became a :class:`HybridHHMM` (attributes ``tcn_``,
    ``tcn_causal_``) load into the new layout (:meth:`__setstate__`) and predict as before.
    """

    name = "hybrid_tcn"

    def __init__(self, grammar: Grammar | None = None, config: BaselineConfig | None = None,
                 layout: FeatureLayout | None = None, random_state: int | None = 0,
                 tcn: TCNConfig | None = None, emission_weight: float | str = 1.0,
                 calibrate: bool | str = False) -> None:
        super().__init__(grammar, config, layout, random_state, classifier="tcn", calibrate=calibrate,
                         emission_weight=emission_weight, tcn=tcn or TCNConfig())

    def __setstate__(self, state: dict) -> None:
        """Restore a saved state; the layout before the merge into :class:`HybridHHMM` (the two
        fitted networks as ``tcn_`` and ``tcn_causal_``) is converted, nothing is refitted."""
        state = dict(state)
        if "tcn_" in state and "classifier_" not in state:
            M = state["grammar"].n_aps
            for old, new in (("tcn_", "classifier_"), ("tcn_causal_", "online_classifier_")):
                cal = CalibratedClassifier(state.pop(old), M, "none")
                cal.estimator_, cal.calibrated_, cal.classes_ = cal.estimator, False, np.arange(M)
                cal.platt_, cal.temperature_, cal.fold_, cal.oof_proba_ = np.zeros((M, 2)), 1.0, None, None
                state[new] = cal
            w = state.pop("tcn_emission_weight", state.get("emission_weight_", 1.0))
            state.update(classifier="tcn", level="ap", calibrate=False, calibration_method="none",
                         max_frames=None, observation="scaled", online_classifier=None, emission_weight=w)
        self.__dict__.update(state)
