"""Identification of hysteresis models: online recursive Preisach (on H(u) itself, or
through a known linear path, and recursive NNLS on the level through it), offline NNLS
(plain and refined) and KP fits.

All follow the estimator habit: settings in ``__init__``, ``fit(u, y)`` returns ``self``,
fitted attributes end in ``_``, ``partial_fit`` for online updates.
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

__all__ = ["FilteredPreisachIdentifier", "KPFit", "LinearPath", "PreisachNNLS",
           "RecursiveNNLSIdentifier", "RecursivePreisachIdentifier", "RefinedPreisachNNLS",
           "RelayIndex",
           "filtered_relay_regressors", "refine_relays", "relay_groups", "relay_states"]
