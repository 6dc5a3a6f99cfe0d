"""Faster numba compiles in the test processes (tests/conftest.py installs this).

Nothing here changes what numba compiles or what a test asserts; it changes where on the
interpreter's frame stack a compile runs and how often the cyclic garbage collector runs
meanwhile. Most of the suite's time is numba compiling closed-loop variants, and much of
a compile is ``InlineInlinables`` deep-copying IR: millions of short recursive calls and
new objects. (msmctl._numba already copies each inlined callee once instead of once per
block; on top of that, this module took the non-realtime phase from 209 s to 168 s, cold,
measured 2026-12-21.)

1. Frame-stack chunks (CPython 3.11). The interpreter keeps Python frames in 16 KiB
   chunks and frees a chunk as soon as the frame at its start returns, so a recursion
   that keeps crossing one chunk boundary maps and unmaps 16 KiB on every crossing
   (python/cpython#142183, fixed in 3.13 and later). Where the boundary falls depends on
   how deep the caller's stack is: under pytest-xdist (execnet's frames below pytest's)
   the same compile took 38 s instead of 17 s, with 15 s of it in the kernel (93,000
   mmap/munmap pairs in 10 s). Every compile here starts at the beginning of a fresh
   chunk instead, whatever the depth of its caller, so it runs the same way in a plain
   pytest process, an xdist worker or anywhere else (and, as measured, without the churn).
   On other Python versions, or if the thread state's layout is not the expected one
   (checked at install), this part stays off.
2. The collector's first generation is collected every 100,000 allocations instead of
   every 700 while a compile runs (set back afterwards): one closed-loop variant 12.9 s
   -> 8.4 s standalone, about 200 MB more at its peak.
"""

from __future__ import annotations

import ctypes
import gc
import sys
import threading

#: gc thresholds while a compile runs (generation 0, 1, 2)
COMPILE_GC_THRESHOLD = (100_000, 50, 100)

_STATE = {"index": None, "installed": False, "depth": 0, "saved": None}
_LOCK = threading.Lock()
_PADS: dict[int, object] = {}


# --------------------------------------------------------------------------- frame stack
def _thread_state() -> int:
    get = ctypes.pythonapi.PyThreadState_Get
    get.restype = ctypes.c_void_p
    return get()


def _find_datastack() -> int | None:
    """Word index in PyThreadState of (datastack_chunk, datastack_top, datastack_limit):
    three pointers with chunk < top < limit and limit - chunk a power of two >= 16 KiB."""
    words = (ctypes.c_uint64 * 96).from_address(_thread_state())
    for i in range(94):
        chunk, top, limit = words[i], words[i + 1], words[i + 2]
        size = limit - chunk
        if chunk and chunk < top < limit and size >= 16384 and size & (size - 1) == 0:
            return i
    return None


def _position() -> tuple[int, int, int]:
    """(chunk address, top and limit in words from the chunk's start) of this thread."""
    w = (ctypes.c_uint64 * 3).from_address(_thread_state() + 8 * _STATE["index"])
    return w[0], (w[1] - w[0]) // 8, (w[2] - w[0]) // 8


def _pad(n: int):
    """``pad(fn, a, k)``: calls ``fn(*a, **k)`` from a frame with ``n`` extra slots."""
    pad = _PADS.get(n)
    if pad is None:
        body = f"    if 0:\n        {' = '.join(f'_{i}' for i in range(n))} = None\n" if n else ""
        namespace: dict = {}
        exec(f"def pad(fn, a, k):\n{body}    return fn(*a, **k)\n", namespace)
        pad = _PADS[n] = namespace["pad"]
    return pad


def _frame_words(func) -> int:
    """Words a call of ``func`` takes on the frame stack (CPython 3.11: 9 words of frame
    header, the locals, cells and free variables, and the evaluation stack)."""
    code = func.__code__
    names = set(code.co_varnames) | set(code.co_cellvars)
    return 9 + len(names) + len(code.co_freevars) + code.co_stacksize


def _step(fn, a, k):
    return fn(*a, **k)


def at_chunk_start(fn, *a, **k):
    """``fn(*a, **k)``, called from the start of a new frame-stack chunk."""
    _, top, limit = _position()
    room = limit - top - 1  # a frame fits while top + its words < limit
    n = room - _frame_words(_pad(0))
    while n >= 0 and _frame_words(_pad(n)) > room:
        n -= 1
    if n < 0:  # no room for a pad frame: the pad starts a new chunk; once more from there
        return _pad(0)(at_chunk_start, (fn, *a), k)
    # the pad fills this chunk (to its last word or so), and _step's frame starts the next
    return _pad(n)(_step, (fn, a, k), {})


def _chunk_start_works() -> bool:
    """Whether calls through :func:`at_chunk_start` land in a new chunk, at one offset
    from its start, from callers at any depth (else the thread state's layout is not the
    expected one: leave it off). Where the caller's chunk has less room left than a pad
    frame takes (under 1 % of depths) the call lands elsewhere in a new chunk."""

    def probe():
        return _position()

    def descend(k):
        if k == 0:
            before = _position()
            return before, at_chunk_start(probe)
        return descend(k - 1)

    offsets = []
    for depth in range(0, 300, 3):
        before, inside = descend(depth)
        if inside[0] == before[0]:
            return False
        offsets.append(inside[1])
    return max(offsets.count(o) for o in offsets) >= 0.9 * len(offsets)


# --------------------------------------------------------------------------- the hook
def _compile_with(orig):
    def compile(self, sig):
        with _LOCK:
            if _STATE["depth"] == 0:
                _STATE["saved"] = gc.get_threshold()
                gc.set_threshold(*COMPILE_GC_THRESHOLD)
            _STATE["depth"] += 1
        try:
            if _STATE["index"] is not None:
                return at_chunk_start(orig, self, sig)
            return orig(self, sig)
        finally:
            with _LOCK:
                _STATE["depth"] -= 1
                if _STATE["depth"] == 0:
                    gc.set_threshold(*_STATE["saved"])

    compile.__wrapped__ = orig
    compile.__doc__ = orig.__doc__
    return compile


def install() -> dict:
    """Wrap numba's ``Dispatcher.compile`` (once); returns what is on."""
    if not _STATE["installed"]:
        if sys.implementation.name == "cpython" and sys.version_info[:2] == (3, 11):
            _STATE["index"] = _find_datastack()
            if _STATE["index"] is not None and not _chunk_start_works():
                _STATE["index"] = None
        from numba.core.dispatcher import Dispatcher

        Dispatcher.compile = _compile_with(Dispatcher.compile)
        _STATE["installed"] = True
    return {"chunk_start": _STATE["index"] is not None, "gc_threshold": COMPILE_GC_THRESHOLD}
