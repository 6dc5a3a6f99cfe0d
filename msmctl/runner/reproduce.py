"""``msmctl reproduce`` (what ``make run`` calls): every thesis spec on the simulation
backend, then the report; ``--backend udp`` (what ``make hardware`` calls): the hardware
specs of section 5.4 (``experiments/thesis/hardware/``) on a target, then the report.

Each spec under ``experiments/thesis/`` -- the checkout's, or the copies an installed wheel
carries (:func:`msmctl.resources.experiments_dir`) -- runs through the parallel, resumable
sweep engine (the K lists of the tuning and adaptive specs are grid axes), into
``results/<spec name>/``; a repeated run recomputes nothing already done. Then
``msmctl report results`` writes ``results/report.md``, ``results/tables/`` and
``results/figures/``.

On the hardware backend without ``--target``, each spec gets a local emulator of its own
plant (:class:`msmctl.backends.target.TargetProcess`, a fresh key in a temporary directory),
started and stopped by the command; with ``--target`` the runs go to that target (a real
rig) with the key of ``--key-file``.
"""

from __future__ import annotations

import fnmatch
import os
import sys
import time
from collections.abc import Sequence
from contextlib import contextmanager
from pathlib import Path

from msmctl import resources
from msmctl.errors import SpecError
from msmctl.report import write_report
from msmctl.runner.execute import hardware_link, prepare
from msmctl.runner.pool import run_sweep

THESIS_DIR = resources.experiments_dir() / "thesis"
HARDWARE_DIR = THESIS_DIR / "hardware"


def thesis_specs(backend: str = "sim") -> list[Path]:
    """The thesis specs, in order (figures of chapter 2 first, tables of chapter 5 last);
    on the hardware backend those of section 5.4."""
    return sorted((THESIS_DIR if backend == "sim" else HARDWARE_DIR).glob("*.yaml"))


def _line(outcome) -> str:
    m = outcome.metrics
    parts = []
    for key, fmt in (
        ("rmse_m", "RMSE {:.3g} m"),
        ("energy_A2s", "E {:.4g} A^2 s"),
        ("val_nrmse", "val NRMSE {:.3g}"),
        ("val_rmse_m", "val RMSE {:.3g} m"),
        ("y_pp", "y p-p {:.4g}"),
    ):
        if isinstance(m.get(key), float | int):
            parts.append(fmt.format(m[key]))
    cached = " (cached)" if getattr(outcome, "cached", False) else ""
    return f"  {outcome.status:<11} {outcome.label[:48]:<48} {'  '.join(parts)}{cached}"


def _progress(text: str, start: float) -> None:
    print(
        f"msmctl reproduce: {text} ({time.perf_counter() - start:.0f} s elapsed)",
        file=sys.stderr,
        flush=True,
    )


def main(
    specs: list[Path] | tuple | None = None,
    results: str | os.PathLike = "results",
    workers: int | None = None,
    *,
    backend: str = "sim",
    target: str | None = None,
    key_file: str | os.PathLike | None = None,
    sets: Sequence[str] = (),
    only: str | None = None,
) -> int:
    """Run each spec, then the report.

    Parameters
    ----------
    specs : sequence of path-like, optional
        The specs to run (default :func:`thesis_specs` of the backend).
    results : path-like
        Output directory: one folder per spec, then the report.
    workers : int, optional
        Local worker processes (default: one per core; the hardware runs one at a time).
    backend, target, key_file
        ``udp``: the hardware specs on ``target`` (default: a local emulator per spec).
    sets : sequence of str
        ``key.path=value`` overrides applied to every spec (e.g. a shorter ``sim.duration``).
    only : str, optional
        Run only the specs whose name matches this glob (e.g. ``table5_4*``).

    Returns
    -------
    int
        The worst exit code: 0 ok, 1 a run failed, 2 a bad spec, 130 interrupted.
    """
    results = Path(results)
    worst = 0
    start = time.perf_counter()
    specs = list(specs) if specs else thesis_specs(backend)
    if only:
        specs = [s for s in specs if fnmatch.fnmatch(Path(s).stem, only)]
    if not specs:  # e.g. a wheel built without its data
        where = THESIS_DIR if backend == "sim" else HARDWARE_DIR
        print(
            f"msmctl: error: no thesis specs in {where}" + (f" match {only!r}" if only else ""),
            file=sys.stderr,
        )
        return 2
    prepared = []
    link = None
    for spec in specs:
        try:
            prepared.append((spec, prepare(spec, sets, backend)))
            if backend != "sim" and target is not None and link is None:
                link = hardware_link(target, key_file=key_file)
        except SpecError as exc:
            print(f"msmctl: error: {exc.one_line()}", file=sys.stderr)
            worst = max(worst, 2)
    if worst:
        return worst
    total, done = sum(len(runs) for _, runs in prepared), 0
    for spec, runs in prepared:
        # progress on stderr (stdout keeps the results): runs done of total, spec, elapsed
        _progress(
            f"[{done}/{total} runs] {resources.shown_path(spec)}: {len(runs)} runs starting", start
        )
        t0 = time.perf_counter()
        with _target(spec, backend, link) as spec_link:
            sweep = run_sweep(
                runs,
                results / runs[0].spec.name,
                workers=None if spec_link else workers,
                link=spec_link,
            )
        # experiments/thesis/x.yaml, in a checkout and in an installed package alike
        print(
            f"{resources.shown_path(spec)}: {len(sweep.runs)} runs in "
            f"{time.perf_counter() - t0:.1f} s ({sweep.n_cached} cached)"
        )
        for outcome in sweep.runs:
            print(_line(outcome))
        worst = max(worst, sweep.exit_code)
        done += len(runs)
        _progress(f"[{done}/{total} runs] {resources.shown_path(spec)}: done", start)
        if sweep.interrupted:
            return 130
    _progress(f"[{done}/{total} runs] writing the report", start)
    report = write_report(results, progress=lambda text: _progress(f"report: {text}", start))
    print(f"report: {report.report}  ({time.perf_counter() - start:.0f} s in all)")
    for problem in report.problems:
        print(f"  note: {problem}")
    return worst


@contextmanager
def _target(spec: Path, backend: str, link):
    """The link a spec's runs go to: None (simulation), the given one, or a local
    msmtarget with the ``sim`` I/O simulating the spec's plant, started here and stopped
    when the spec is done."""
    if backend == "sim" or link is not None:
        yield link
        return
    from msmctl.backends.msmtarget import LocalTarget
    from msmctl.backends.udp import Link
    from msmctl.build import plant_file_for_spec

    with LocalTarget(plant_file_for_spec(str(spec))) as tp:
        yield Link(tp.address, str(tp.key_file))


if __name__ == "__main__":
    sys.exit(main())
