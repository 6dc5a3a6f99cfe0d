"""msmctl._numba's inliner patch (one deepcopy of a callee's blocks instead of one per
block) compiles the same code as numba's own inliner (skipped on a numba whose inliner is
not the source the patch was checked against: there the patch stays off).

Each side compiles in a fresh process (the patch is applied once per process, before the
first compile), with the on-disk cache off, a small kernel of nested ``inline="always"``
step functions shaped like the closed loop's (arrays read in one block, scalars returned):
the results must be equal bit for bit and the assembly identical.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

KERNEL = textwrap.dedent("""\
    import hashlib, json, re, sys
    import numpy as np
    from msmctl._numba import _INLINER, njit

    @njit(inline="always")
    def lti(x, a, b, u):
        return a * x + b * u

    @njit(inline="always")
    def relay_sum(w, lo, hi, state, u):
        s = 0.0
        for i in range(w.size):
            if u >= hi[i]:
                state[i] = 1.0
            elif u <= lo[i]:
                state[i] = 0.0
            s += w[i] * state[i]
        return s

    @njit(inline="always")
    def pi(i_state, e, kp, ki):
        i_state = i_state + ki * e
        return i_state, kp * e + i_state

    @njit
    def loop(r, w, lo, hi):
        state = np.zeros(w.size)
        y = np.zeros(r.size)
        x = 0.0
        i_state = 0.0
        for k in range(r.size):
            i_state, u = pi(i_state, r[k] - x, 0.3, 0.01)
            h = relay_sum(w, lo, hi, state, u)
            x = lti(x, 0.9, 0.1, h)
            y[k] = x
        return y

    rng = np.random.default_rng(1)
    lo = np.sort(rng.uniform(0, 1, 40)); hi = lo + rng.uniform(0, 1, 40)
    y = loop(np.sin(np.linspace(0, 20, 3000)) + 1.0, rng.uniform(0, 1, 40), lo, hi)
    (asm,) = loop.inspect_asm().values()
    # older numba embeds object addresses (pickle buffers, the CPU context), which differ
    # between any two compiles: they are not the code
    asm = re.sub(r"(\\.const\\.pickle(?:buf|data)\\.)\\d+|0x[0-9a-f]+", r"\\1N", asm)
    print(json.dumps({"patched": _INLINER["patched"],
                      "y": hashlib.sha256(y.tobytes()).hexdigest(),
                      "asm": hashlib.sha256(asm.encode()).hexdigest()}))
""")


def _compile(tmp_path, patch: str) -> dict:
    script = tmp_path / "kernel.py"
    script.write_text(KERNEL)
    env = {**os.environ, "MSMCTL_NUMBA_INLINE_PATCH": patch}
    env.pop("NUMBA_CACHE_DIR", None)
    env.pop("MSMCTL_NUMBA_CACHE", None)  # compile in memory: nothing cached
    proc = subprocess.run(
        [sys.executable, str(script)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


def test_the_patched_inliner_compiles_what_numbas_own_compiles(tmp_path):
    patched, plain = _compile(tmp_path, "1"), _compile(tmp_path, "0")
    if not patched["patched"]:  # a numba whose inliner changed: the patch stays off
        import numba

        pytest.skip(
            f"numba {numba.__version__}: InlineWorker.inline_ir is not the source "
            f"the patch was checked against"
        )
    assert plain["patched"] is False
    assert patched["y"] == plain["y"]
    assert patched["asm"] == plain["asm"]
