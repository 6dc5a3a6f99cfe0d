"""msmtarget on this machine: build it from its C sources, and run its ``sim`` backend.

The C11 target lives in ``target/`` of a checkout (a wheel carries the sources in
``msmctl/_data/target``). :func:`binary` builds it with ``make`` the first time it is
needed (a checkout builds in place; an installed msmctl in a cache folder), under a file
lock so that parallel test workers build it once. :class:`LocalTarget` starts one
msmtarget process on 127.0.0.1 with a simulated plant (a plant file written from a spec by
:func:`msmctl.build.plant_file_for_spec`), a key and a log folder of its own, and stops it.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from msmctl._version import __version__
from msmctl.backends import protocol as proto

_PACKAGE = Path(__file__).resolve().parent.parent


def source_dir() -> Path:
    """The folder of msmtarget's C sources (the checkout's ``target/``, else the wheel's)."""
    for candidate in (_PACKAGE.parent / "target", _PACKAGE / "_data" / "target"):
        if (candidate / "msm.h").is_file():
            return candidate
    raise FileNotFoundError("msmtarget's C sources are not installed with this msmctl")


def missing_toolchain() -> str | None:
    """Why msmtarget cannot be built here (no C compiler, no make, no libcrypto headers),
    or None."""
    if shutil.which(os.environ.get("CC", "cc")) is None:
        return "no C compiler (cc) on PATH"
    if shutil.which("make") is None:
        return "no make on PATH"
    if not any(
        Path(p, "openssl", "hmac.h").is_file() for p in ("/usr/include", "/usr/local/include")
    ):
        return "no OpenSSL headers (Debian: apt-get install libssl-dev)"
    return None


def build_dir(sanitized: bool = False) -> Path:
    """Where :func:`binary` builds: the sources' own ``build/`` when writable, else a
    per-version cache folder."""
    src = source_dir()
    sub = "build-asan" if sanitized else "build"
    if os.access(src, os.W_OK):
        return src / sub
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "msmctl" / f"target-{__version__}" / sub


def binary(program: str = "msmtarget", sanitized: bool = False) -> Path:
    """The path of a built msmtarget program (``msmtarget`` or ``msmtarget-replay``),
    building it first if needed (``make``, quiet unless it fails).

    Raises ``RuntimeError`` with the reason when it cannot be built.
    """
    why = missing_toolchain()
    if why:
        raise RuntimeError(f"cannot build msmtarget: {why}")
    src = source_dir()
    out = build_dir(sanitized)
    work = out.parent
    if work != src:  # an installed msmctl: build from a copy of the sources
        work.mkdir(parents=True, exist_ok=True)
        if not (work / "msm.h").is_file():
            shutil.copytree(src, work, dirs_exist_ok=True)
    with open(work / ".build-lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        goal = "asan" if sanitized else "all"
        res = subprocess.run(["make", "-s", "-C", str(work), goal], capture_output=True, text=True)
        if res.returncode != 0:
            tail = (res.stderr or res.stdout).strip().splitlines()[-5:]
            raise RuntimeError("cannot build msmtarget: make failed: " + " | ".join(tail))
    path = out / program
    if not path.is_file():
        raise RuntimeError(f"cannot build msmtarget: {path} missing after make")
    return path


class LocalTarget:
    """One msmtarget process on 127.0.0.1 with the ``sim`` backend.

    Parameters
    ----------
    plant : bytes
        A sim plant file's bytes (:func:`msmctl.build.plant_file_for_spec`).
    key_file : path-like, optional
        The key (created if missing); default a new key in a temporary folder.
    log_dir : path-like, optional
        Where the target keeps its logs; default a temporary folder (so kept logs survive
        a restart of the target only when the caller passes one).
    sanitized : bool
        Run the AddressSanitizer/UBSan build (the tests do).
    realtime : bool
        Let the loop thread ask for SCHED_FIFO and mlockall.
    extra : dict, optional
        More config keys (``rated_hi``, ``heartbeat_min``, ...).
    """

    def __init__(
        self,
        plant: bytes,
        *,
        key_file: str | os.PathLike | None = None,
        log_dir: str | os.PathLike | None = None,
        sanitized: bool = False,
        realtime: bool = True,
        extra: dict | None = None,
        start_timeout: float = 20.0,
    ) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="msmtarget-")
        tmp = Path(self._tmp.name)
        self.key_file = Path(key_file) if key_file else tmp / "target.key"
        self.key, _ = proto.load_or_create_key(self.key_file)
        self.log_dir = Path(log_dir) if log_dir else tmp / "logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.plant_file = tmp / "plant.bin"
        self.plant_file.write_bytes(plant)
        self.stderr_path = tmp / "stderr.txt"
        conf = {
            "io": "sim",
            "bind": "127.0.0.1:0",
            "key_file": str(self.key_file),
            "log_dir": str(self.log_dir),
            "plant": str(self.plant_file),
        }
        conf.update(extra or {})
        self.config = tmp / "target.conf"
        self.config.write_text("".join(f"{k} = {v}\n" for k, v in conf.items()))
        port_file = tmp / "port"
        args = [
            str(binary("msmtarget", sanitized)),
            "--config",
            str(self.config),
            "--port-file",
            str(port_file),
        ]
        if not realtime:
            args.append("--no-rt")
        self._err = open(self.stderr_path, "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=self._err
        )
        deadline = time.monotonic() + start_timeout
        self.port = 0
        while time.monotonic() < deadline:
            if port_file.is_file() and port_file.read_text().strip().isdigit():
                self.port = int(port_file.read_text().strip())
                break
            if self.proc.poll() is not None:
                break
            time.sleep(0.01)
        if not self.port:
            self.stop()
            raise RuntimeError(f"msmtarget did not start: {self.stderr().strip()[-400:]}")

    @property
    def address(self) -> str:
        """``127.0.0.1:PORT``."""
        return f"127.0.0.1:{self.port}"

    def stderr(self) -> str:
        """What the target printed (one line per event)."""
        try:
            return self.stderr_path.read_text(errors="replace")
        except OSError:
            return ""

    def kill(self) -> None:
        """SIGKILL, as a crash would."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(10)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM (0 A, log kept), wait; returns the exit status."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._err.close()
        return self.proc.returncode

    def close(self) -> None:
        """Stop the process and remove its temporary folder."""
        self.stop()
        self._tmp.cleanup()

    def __enter__(self) -> LocalTarget:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
