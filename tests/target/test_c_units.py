"""msmtarget's own C tests (target/tests/test_*.c: the v3 codec, the log ring and file, the
config parser, the comedi backend against a stand-in for comedilib), built with
AddressSanitizer and UBSan and run here, so that ``make test`` reports them; skipped, with
the reason, where msmtarget cannot be built."""

from __future__ import annotations

import re
import subprocess

import pytest

from msmctl.backends.msmtarget import binary, build_dir, missing_toolchain, source_dir

pytestmark = pytest.mark.skipif(
    missing_toolchain() is not None, reason=f"msmtarget cannot be built: {missing_toolchain()}"
)

C_TESTS = sorted(p.stem for p in (source_dir() / "tests").glob("test_*.c"))


@pytest.fixture(scope="module")
def built():
    binary("msmtarget", sanitized=True)  # make asan: the programs and the C tests
    return build_dir(sanitized=True)


@pytest.mark.parametrize("name", C_TESTS)
def test_c_unit_tests_pass_under_the_sanitizers(name, built):
    res = subprocess.run(
        [str(built / name)], capture_output=True, text=True, timeout=120, check=False
    )
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-3000:]
    assert "runtime error" not in out and "AddressSanitizer" not in out, out[-3000:]
    m = re.search(r"(\d+) passed, (\d+) failed", out)
    assert m and int(m.group(1)) > 0 and int(m.group(2)) == 0, out[-2000:]


def test_every_c_test_is_run():
    assert {"test_proto", "test_log", "test_config", "test_comedi"} <= set(C_TESTS)
