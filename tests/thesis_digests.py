"""Config hashes and signal digests of every thesis spec, shortened so the table is cheap.

``python tests/thesis_digests.py > tests/data/thesis_digests.json`` records the table (it
was first taken before the package was split into layers); ``test_thesis_digests.py``
recomputes it and compares bit for bit. Every grid point of every spec runs, with the
durations below (the physics and the code paths are the thesis's, only shorter).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "experiments" / "thesis"

#: spec -> --set overrides that shorten it (windows kept inside the shortened run)
SHORT = {
    "fig2_9_hysteresis.yaml": ["sim.duration=1.0"],
    "fig2_10_mesh.yaml": ["sim.duration=1.0"],
    "fig4_2_identification.yaml": ["sim.duration=1.0", "validation.duration=1.0"],
    "fig4_8_actuator.yaml": ["sim.duration=2.0", "validation.duration=1.0"],
    "fig5_8_slope.yaml": ["sim.duration=2.0", "window=[1.5,1.9]"],
    "fig5_9_steps.yaml": ["sim.duration=2.0", "window=[1.5,1.9]"],
    "table5_1_adaptive.yaml": ["sim.duration=1.5", "identifier.duration=1.0",
                               "control.window=[1.2,1.4]", "validation.duration=1.0"],
    "table5_2_tuning.yaml": ["sim.duration=2.0", "window=[1.5,1.9]"],
    "table5_3_tracking.yaml": ["sim.duration=2.0", "window=[1.5,1.9]"],
    "table5_4_energy.yaml": ["sim.duration=2.0", "window=[1.5,1.9]"],
}


def signal_digests(path: Path) -> dict[str, str]:
    """sha256 of each signal's float64 bytes in a run file."""
    import h5py
    import numpy as np

    out = {}
    with h5py.File(path, "r") as f:
        for name in sorted(f["signals"]):
            data = np.ascontiguousarray(f["signals"][name][()], dtype=np.float64)
            out[name] = hashlib.sha256(data.tobytes()).hexdigest()[:16]
    return out


def digests(spec: str, out_dir: Path) -> dict[str, dict]:
    """Run one shortened thesis spec through the CLI; config hash -> signal digests."""
    cmd = [sys.executable, "-m", "msmctl", "run", str(SPECS / spec), "--out",
           str(out_dir), "--json"]
    for s in SHORT[spec]:
        cmd += ["--set", s]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{spec}: exit {proc.returncode}: {proc.stderr[-2000:]}")
    runs = json.loads(proc.stdout)
    runs = runs["runs"] if isinstance(runs, dict) else runs
    table = {}
    for run in runs:
        table[run["config_hash"]] = {"label": Path(run["file"]).name,
                                     "status": run["status"],
                                     "signals": signal_digests(Path(run["file"]))}
    return table


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        table = {spec: digests(spec, Path(tmp) / spec) for spec in SHORT}
    json.dump(table, sys.stdout, indent=1, sort_keys=True)
    print()


if __name__ == "__main__":
    main()
