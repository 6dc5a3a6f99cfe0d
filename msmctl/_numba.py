"""The one place where numba options live.

No ``fastmath``: relay switching at thresholds must not depend on reordered arithmetic;
``nogil`` so kernels can run in threads.

Step functions that the closed loop calls every sample are ``@njit(inline="always")``:
numba passes each array argument as its seven struct fields, so a call to a step function
over several state arrays costs more than its arithmetic. An inlined body must stay free
of array slices, allocations and branches after which an array is still used: those put
reference counting into the caller's loop, which then costs several times its arithmetic
per sample (``benchmarks/bench_loop.py`` compares the kernel with a plain loop). The rule
behind it: numba increfs each array an inlined body binds and decrefs it after its last
use; LLVM prunes the pair only when that last use (so the decref) lies in one block with
no call between. So an inlined step reads every array last in one unconditional block (one
exit; see ``_preisach_fast_step``, ``_interp_flat``), and the closed loop keeps scalars
(G's and F's states, the integrator, the delay's position) in registers through the
``*_core`` step functions, which return them. Run-time flags inside the loop defeat this
(every dead branch keeps its own decref): ``msmctl.blocks.loop.kernel`` compiles one
variant per mode and block kinds, with those as closure constants.

The on-disk cache is switched on explicitly, by :func:`enable_cache` (the CLI, Dask
workers and :func:`msmctl.run_spec` call it before any kernel module is imported; child
processes inherit the choice through ``MSMCTL_NUMBA_CACHE``), never by importing a
module: a library user who imports ``msmctl.blocks.loop`` gets kernels compiled in memory
and numba's settings untouched (the one process-wide change is the inliner patch below,
which changes how long numba compiles, not what). numba's cache is keyed by the source
file of the *outer* function only, so a change in a kernel it calls from another module
would leave a stale cached loop behind; unless ``NUMBA_CACHE_DIR`` is set by the user,
the cache lives in a directory named by a hash of the package's kernel sources
(``~/.cache/msmctl/numba/<hash>``): any change to a kernel gets a fresh cache, and
processes of the same version share one (numba's cache writes are safe across processes).
Without a writable location msmctl compiles in memory and says so once on stderr.

Compile time: numba's inliner copies a callee's IR one block at a time, each block with
its own deepcopy memo, so every block copies the function's whole variable scope again
(numba/numba#8989): O(blocks x variables) per inlined call, and the closed loop inlines
nested step functions, so most of a closed-loop variant's cold compile goes there.
:func:`_share_scope_when_inlining` makes the copy one deepcopy of all blocks (one memo),
so the copied blocks share one scope as the original's do; the same IR comes out (the
digest tests hold bit for bit, the compiled loops' assembly is identical), several times
sooner (``benchmarks/bench_compile.py`` times a cold compile with and without it).
It is applied when the first msmctl kernel is decorated and then holds for the whole
process, the user's own numba functions included; it patches only the numba source it was
checked against (otherwise numba stays as it is), and ``MSMCTL_NUMBA_INLINE_PATCH=0`` in
the environment leaves it off.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from pathlib import Path

JIT_OPTIONS = {"nogil": True, "fastmath": False, "error_model": "numpy"}

#: whether kernels decorated from now on cache to disk (see :func:`enable_cache`)
_CACHE = {"enabled": False, "dir": None, "warned": False}
#: set by :func:`enable_cache` for child processes (sweep workers, the UDP target), which
#: inherit the parent's choice
CACHE_ENV = "MSMCTL_NUMBA_CACHE"


def _source_hash() -> str:
    """Hash of the package's kernel sources: the files that define jitted functions."""
    root = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"@njit" in text:  # only kernel modules can leave a stale compiled loop behind
            h.update(str(path.relative_to(root)).encode())
            h.update(text)
    return h.hexdigest()[:16]


def default_cache_dir() -> str:
    """``$XDG_CACHE_HOME/msmctl/numba/<source hash>`` (default ``~/.cache/...``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "msmctl", "numba", _source_hash())


def writable_dir(directory: str) -> bool:
    """Whether ``directory`` exists (or can be created) and takes a new file."""
    try:
        os.makedirs(directory, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".probe"):
            pass
    except OSError:
        return False
    return True


def enable_cache() -> str | None:
    """Switch numba's on-disk cache on for kernels compiled from now on.

    Uses ``NUMBA_CACHE_DIR`` if the user set it, else :func:`default_cache_dir`, and exports
    the choice so child processes (sweep workers, the UDP target) share it. Returns the
    directory, or None (with one note on stderr) when none is writable: kernels are then
    compiled in memory.
    """
    if _CACHE["enabled"]:
        return _CACHE["dir"]
    directory = os.environ.get("NUMBA_CACHE_DIR") or default_cache_dir()
    if not writable_dir(directory):
        if not _CACHE["warned"]:
            print(
                f"msmctl: note: numba cache {directory} is not writable; compiling in "
                f"memory (each process compiles its kernels once)",
                file=sys.stderr,
            )
            _CACHE["warned"] = True
        return None
    os.environ["NUMBA_CACHE_DIR"] = directory
    os.environ[CACHE_ENV] = "1"
    if "numba" in sys.modules:  # imported before us: make it re-read the environment
        from numba.core import config as numba_config

        numba_config.reload_config()
    _CACHE.update(enabled=True, dir=directory)
    return directory


#: the lines of numba's ``InlineWorker.inline_ir`` that copy the callee block by block
_COPY_PER_BLOCK = """\
        kernel_copy.blocks = {}
        for block_label, block in the_ir.blocks.items():
            new_block = copy.deepcopy(the_ir.blocks[block_label])
            kernel_copy.blocks[block_label] = new_block
"""
_COPY_ONCE = """\
        kernel_copy.blocks = copy.deepcopy(the_ir.blocks)
"""
_INLINER = {"checked": False, "patched": False}


def _share_scope_when_inlining() -> bool:
    """Replace numba's ``InlineWorker.inline_ir`` by the same function with the callee's
    blocks copied in one deepcopy (see the module docstring). Applied once; returns whether
    it is in place (False: numba's source is not the one this was checked against, or
    ``MSMCTL_NUMBA_INLINE_PATCH=0``)."""
    if _INLINER["checked"]:
        return _INLINER["patched"]
    _INLINER["checked"] = True
    if os.environ.get("MSMCTL_NUMBA_INLINE_PATCH", "1") == "0":
        return False
    import inspect
    import textwrap

    try:
        from numba.core import inline_closurecall as icc

        src = textwrap.dedent(inspect.getsource(icc.InlineWorker.inline_ir))
    except (ImportError, AttributeError, OSError, TypeError):
        return False
    if src.count(_COPY_PER_BLOCK) != 1:
        return False
    namespace = dict(vars(icc))
    try:
        exec(compile(src.replace(_COPY_PER_BLOCK, _COPY_ONCE), icc.__file__, "exec"), namespace)
        patched = namespace["inline_ir"]
    except Exception:  # whatever went wrong, numba's own inliner stays: slower, not wrong
        return False
    icc.InlineWorker.inline_ir = patched
    _INLINER["patched"] = True
    return True


class LazyKernel:
    """A kernel decorated by :func:`njit`: numba is imported and the dispatcher made (its
    compile, or its load from the disk cache, follows at the first call, as numba's own)
    only when the kernel is first used, so importing a kernel module costs neither numba's
    import nor a dispatcher per function.

    Calls and attributes (``py_func``, ``stats``, ``inspect_asm`` ...) go to the dispatcher.
    When it is made, every kernel its function reads (module globals, attributes of msmctl
    modules, closure cells) is made first and bound in place of its proxy, so numba, which
    types a jitted function's globals when it compiles, sees dispatchers only.
    """

    def __init__(self, func, opts: dict) -> None:
        self._func = func
        self._opts = opts
        self._dispatcher = None
        # what functools.wraps would copy: help(), pytest and the docs see the function
        self.__doc__ = func.__doc__
        self.__name__ = func.__name__
        self.__qualname__ = func.__qualname__
        self.__module__ = func.__module__
        self.__wrapped__ = func

    def dispatcher(self):
        """The numba dispatcher, made on first use (see the class docstring)."""
        d = self._dispatcher
        if d is None:
            d = self._make()
        return d

    def _make(self):
        import numba

        _share_scope_when_inlining()
        func = self._func
        _bind_dependencies(func)
        cache = bool(_CACHE["enabled"]) or os.environ.get(CACHE_ENV) == "1"
        d = numba.njit(**{**JIT_OPTIONS, "cache": cache, **self._opts})(func)
        self._dispatcher = d
        g = func.__globals__
        if g.get(func.__name__) is self:  # the defining module calls the dispatcher itself
            g[func.__name__] = d
        return d

    def __call__(self, *args, **kwargs):
        return self.dispatcher()(*args, **kwargs)

    def __getattr__(self, name: str):
        if name.startswith("_"):  # private and dunder names: not the dispatcher's
            raise AttributeError(name)
        return getattr(self.dispatcher(), name)

    def __repr__(self) -> str:
        state = "made" if self._dispatcher is not None else "not yet made"
        return f"<msmctl kernel {self.__qualname__} ({state})>"


def _code_names(code) -> set[str]:
    """Global and attribute names a code object and its nested code objects read."""
    names = set(code.co_names)
    for const in code.co_consts:
        if hasattr(const, "co_names"):
            names |= _code_names(const)
    return names


def _bind_dependencies(func) -> None:
    """Make the dispatcher of every :class:`LazyKernel` ``func`` reads and bind it where
    ``func`` finds it (its module's globals, an msmctl module's attribute, a closure cell)."""
    g = func.__globals__
    names = _code_names(func.__code__)
    for name in names:
        value = g.get(name)
        if isinstance(value, LazyKernel):
            g[name] = value.dispatcher()
        elif isinstance(value, type(sys)) and value.__name__.startswith("msmctl"):
            for attr in names:  # ``K.kernel`` inside a kernel: numba reads the attribute
                inner = value.__dict__.get(attr)
                if isinstance(inner, LazyKernel):
                    setattr(value, attr, inner.dispatcher())
    for cell in func.__closure__ or ():
        try:
            value = cell.cell_contents
        except ValueError:  # a cell not yet filled
            continue
        if isinstance(value, LazyKernel):
            cell.cell_contents = value.dispatcher()


def njit(*args, **kwargs):
    """``numba.njit`` with the project's options (``@njit`` or ``@njit(...)``), made lazily
    (:class:`LazyKernel`: numba is imported at the first use of a kernel, not at import);
    cached on disk once :func:`enable_cache` has run before that first use."""
    if args and callable(args[0]) and not kwargs and len(args) == 1:
        return LazyKernel(args[0], {})
    if args:
        raise TypeError("njit: msmctl kernels take options by keyword only (no signatures)")

    def decorate(func):
        return LazyKernel(func, kwargs)

    return decorate
