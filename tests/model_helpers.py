"""Shared helpers of the tests that fit every model kind: a small MS-TCN for the torch kinds.

The registry's default :class:`~activity.baselines.tcn.TCNConfig` (3 stages x 9 layers x 32
channels, 40 epochs) costs 5-7 s of CPU per network on the toy corpora, and the ``tcn`` and
``hybrid_tcn`` kinds train two networks each (acausal and causal). Tests whose claims do not
depend on the network's size (storage round trips, NaN handling, beating chance by a margin)
train :data:`TEST_TCN` instead: about 8x cheaper, and on the 5-activity toy corpus of
tests/test_baselines_models.py within 0.01 of the default's AP accuracy (0.833 vs 0.835, seed 0).
The default configuration is still trained by
tests/test_baselines_models.py::test_noise_free_deterministic_grammar_is_recovered_exactly.
"""

from __future__ import annotations

from typing import Any

from activity.baselines.tcn import TCNConfig

#: 2 stages x 6 layers x 16 channels, 15 epochs, no dropout.
TEST_TCN = TCNConfig(n_stages=2, n_layers=6, n_channels=16, epochs=15, batch_size=3, learning_rate=1e-2,
                     dropout=0.0)


def with_test_tcn(model: Any) -> Any:
    """``model`` (unfitted) with :data:`TEST_TCN` as its network configuration when it has one
    (``tcn``, ``hybrid_tcn``: the hyper-parameter ``tcn``); other kinds are returned unchanged."""
    if getattr(model, "tcn", None) is not None:  # the SVM/GB hybrids hold tcn=None
        model.tcn = TEST_TCN
    return model
