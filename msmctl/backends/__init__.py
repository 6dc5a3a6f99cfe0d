"""Backends execute an experiment's blocks: ``sim`` (the numba simulation), ``udp`` (a run
on msmtarget over protocol v3), with ``msmtarget``, ``paramset`` and ``protocol`` for the
C target's build, parameter sets and wire format, and ``realtime`` for paced loops."""
