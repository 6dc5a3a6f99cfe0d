"""Identification of hysteresis models: online recursive Preisach (on H(u) itself, or
through a known linear path, and recursive NNLS on the level through it), offline NNLS
(plain and refined) and KP fits.

All follow one estimator surface: settings in ``__init__``; ``fit(u, y, progress=None)``
returns ``self``; ``partial_fit(u, y)`` continues with more samples (online: the state
carries over; offline: the fit again on every sample seen); ``to_model()`` gives the
identified hysteresis model; fitted attributes end in ``_``. An identifier spec
(:mod:`msmctl.spec.identifier`) builds the estimator of its method. Simulated measurements
are :mod:`msmctl.identification.measurement`.
"""

from msmctl.identification.kp_fit import KPFit
from msmctl.identification.nnls import PreisachNNLS, RefinedPreisachNNLS, refine_relays
from msmctl.identification.path import LinearPath, filtered_relay_regressors
from msmctl.identification.recursive import (
    FilteredPreisachIdentifier,
    RecursivePreisachIdentifier,
)
from msmctl.identification.relays import RelayIndex, relay_groups, relay_states
from msmctl.identification.rls import RecursiveNNLSIdentifier

__all__ = [
    "FilteredPreisachIdentifier",
    "KPFit",
    "LinearPath",
    "PreisachNNLS",
    "RecursiveNNLSIdentifier",
    "RecursivePreisachIdentifier",
    "RefinedPreisachNNLS",
    "RelayIndex",
    "filtered_relay_regressors",
    "refine_relays",
    "relay_groups",
    "relay_states",
]
