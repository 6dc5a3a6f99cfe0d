"""`make run`: run the thesis specs through the same function as ``msmctl run``.

Writes under ``results/<name>/`` and prints one summary line per run.
"""

from __future__ import annotations

import sys
from pathlib import Path

#: the thesis specs `make run` reproduces, relative to the repository root
THESIS_SPECS = (
    "experiments/thesis/fig2_9_hysteresis.yaml",
    "experiments/thesis/fig2_10_mesh.yaml",
)


def main(specs: tuple[str, ...] = THESIS_SPECS, results: str = "results") -> int:
    """Run each spec with :func:`msmctl.experiments.execute`; return the worst exit code."""
    from msmctl.errors import SpecError
    from msmctl.experiments import execute

    root = Path(__file__).resolve().parent.parent
    worst = 0
    for rel in specs:
        spec = root / rel
        name = spec.stem
        try:
            execution = execute(spec, out=Path(results) / name)
        except SpecError as exc:
            print(f"msmctl: error: {exc.one_line()}", file=sys.stderr)
            worst = max(worst, 2)
            continue
        print(f"{rel}: {len(execution.runs)} runs")
        for r in execution.runs:
            m = r.metrics
            extra = ""
            if "n_relays" in m:
                extra = f"L={m['n_relays']:4d}  y_pp={m.get('y_pp', float('nan')):.4f}  "
            rtf = m.get("realtime_factor")
            rtf_text = f"{rtf:8.0f}x real time" if isinstance(rtf, float) else ""
            print(f"  {r.status:<11} {r.label:<28} {extra}{rtf_text}  {r.file}")
        worst = max(worst, execution.exit_code)
        if execution.interrupted:
            break
    return worst


if __name__ == "__main__":
    sys.exit(main())
