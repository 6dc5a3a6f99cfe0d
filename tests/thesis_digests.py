"""Config hashes and signal digests of every thesis spec, shortened so the table is cheap.

``python tests/thesis_digests.py > tests/data/thesis_digests.json`` records the table (it
was first taken before the package was split into layers); ``test_thesis_digests.py``
recomputes it and compares bit for bit. Every grid point of every spec runs, with the
durations below (the physics and the code paths are the thesis's, only shorter).

A new thesis spec goes into :data:`SHORT`, and ``python tests/thesis_digests.py --add
SPEC.yaml ...`` records its digests: it rewrites ``tests/data/thesis_digests.json`` with
those specs added (no redirection: the file is read first) and refuses a spec already in
it, so no recorded digest changes.

Bit for bit holds per platform: ``tests/data/thesis_digests_avx2.json`` is the same table
taken on another machine (``python tests/thesis_digests.py > tests/data/thesis_digests_avx2.json``),
and the test accepts a run that matches one table whole (see ``test_thesis_digests.py``).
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
    "table5_1_adaptive.yaml": [
        "sim.duration=1.5",
        "identifier.duration=1.0",
        "control.window=[1.2,1.4]",
        "validation.duration=1.0",
    ],
    "table5_2_tuning.yaml": ["sim.duration=2.0", "window=[1.5,1.9]"],
    "table5_3_tracking.yaml": ["sim.duration=2.0", "window=[1.5,1.9]"],
    "table5_4_energy.yaml": ["sim.duration=2.0", "window=[1.5,1.9]"],
    "fig2_11_density.yaml": ["sim.duration=1.0"],
    "fig3_2_pulses.yaml": ["sim.duration=1.0"],
    "fig3_10_inversion.yaml": ["sim.duration=2.0", "window=[1.5,1.9]"],
    "fig5_4_adaptive_pi.yaml": [
        "sim.duration=1.5",
        "identifier.duration=1.0",
        "control.window=[1.2,1.4]",
        "validation.duration=1.0",
    ],
}
#: the recorded table
TABLE_FILE = Path(__file__).resolve().parent / "data" / "thesis_digests.json"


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
    cmd = [
        sys.executable,
        "-m",
        "msmctl",
        "run",
        str(SPECS / spec),
        "--out",
        str(out_dir),
        "--json",
    ]
    for s in SHORT[spec]:
        cmd += ["--set", s]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{spec}: exit {proc.returncode}: {proc.stderr[-2000:]}")
    runs = json.loads(proc.stdout)
    runs = runs["runs"] if isinstance(runs, dict) else runs
    table = {}
    for run in runs:
        table[run["config_hash"]] = {
            "label": Path(run["file"]).name,
            "status": run["status"],
            "signals": signal_digests(Path(run["file"])),
        }
    return table


def main(argv: list[str] | None = None) -> None:
    """Print the whole table; with ``--add SPEC ...``, add those specs to the stored table
    file (the others' digests are kept as they are)."""
    argv = sys.argv[1:] if argv is None else argv
    add = argv[:1] == ["--add"]
    if add:
        table = json.loads(TABLE_FILE.read_text())
        for spec in argv[1:]:
            if spec not in SHORT or spec in table:
                sys.exit(f"{spec}: expected a spec of SHORT that the table does not hold yet")
        specs = argv[1:]
    else:
        table, specs = {}, list(SHORT)
    with tempfile.TemporaryDirectory() as tmp:
        table.update({spec: digests(spec, Path(tmp) / spec) for spec in specs})
    text = json.dumps(table, indent=1, sort_keys=True) + "\n"
    if add:
        tmp_file = TABLE_FILE.with_suffix(".json.tmp")
        tmp_file.write_text(text)
        tmp_file.replace(TABLE_FILE)
        print(f"{TABLE_FILE}: added {', '.join(specs)}")
    else:
        sys.stdout.write(text)


if __name__ == "__main__":
    main()
