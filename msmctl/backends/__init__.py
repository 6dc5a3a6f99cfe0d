"""Backends execute an experiment's blocks: ``sim`` (numba simulation) now, ``udp``
(hardware over UDP) later."""
