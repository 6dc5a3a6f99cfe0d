"""Bad input never gives a traceback: every case below ends in exactly one line on stderr
that names the file and key (or the option, or the path) and what was expected, exit
status 2 for a user's mistake and 1 for an environment problem, and no run file written.

Each case is ``(id, command, spec or None, extra args, exit code, fragments)``: the spec
(a mapping, or YAML text) is written to ``s.yaml`` in a fresh directory; ``{out}`` and
``{dir}`` in the arguments are replaced by an output directory and that directory.
"""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
from helpers import TINY_SPEC, write_yaml

TRACK = {
    "schema_version": 1,
    "name": "trk",
    "kind": "tracking",
    "seed": 0,
    "sim": {"fs": 2000.0, "duration": 0.5},
    "plant": {"include": "plant/thesis_actuator.yaml"},
    "sensor": {"include": "sensor/ideal.yaml"},
    "controller": {"include": "controller/thesis_pi.yaml"},
    "reference": {"include": "references/sine_0_22mm.yaml"},
    "window": [0.1, 0.4],
}
IDENT = {
    "schema_version": 1,
    "name": "idn",
    "kind": "identification",
    "seed": 1,
    "sim": {"fs": 2000.0, "duration": 0.5},
    "model": {"type": "preisach", "n": 5, "density": "random"},
    "plant": {"dynamics": None},
    "sensor": {"include": "sensor/ideal.yaml", "filter_hz": None},
    "identifier": {"method": "recursive", "mesh": {"n": 5}},
    "excitation": [
        {"type": "sine", "amplitude": 2.5, "offset": 2.5, "frequency": 2.0, "units": "A"}
    ],
    "validation": {"duration": 0.5},
}


def with_(base: dict, path: str, value) -> dict:
    """A deep copy of ``base`` with the dotted ``path`` set (None deletes the key)."""
    data = copy.deepcopy(base)
    node = data
    parts = path.split(".")
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node.setdefault(part, {})
    if value is None and not isinstance(node, list):
        node.pop(parts[-1], None)
    elif isinstance(node, list):
        node[int(parts[-1])] = value
    else:
        node[parts[-1]] = value
    return data


T, I, S = TINY_SPEC, TRACK, IDENT
DEEP = "a: " + "[" * 600 + "]" * 600 + "\n"
BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
    for p, c in zip("abcdefgh", "bcdefghi", strict=True)
)

CASES = [
    # --- the spec file and its YAML
    ("no-file", "run", None, ["{dir}/nope.yaml"], 2, ["nope.yaml", "cannot read"]),
    ("dir-as-spec", "run", None, ["{dir}"], 2, ["cannot read"]),
    ("empty", "run", "", [], 2, ["s.yaml", "empty"]),
    ("top-list", "run", "- 1\n- 2\n", [], 2, ["s.yaml", "mapping"]),
    ("syntax", "run", "name: [1,\n", [], 2, ["s.yaml", "line"]),
    ("tab-indent", "run", "name: x\n\tkind: y\n", [], 2, ["s.yaml", "YAML"]),
    ("duplicate-key", "run", "name: x\nname: y\n", [], 2, ["s.yaml", "twice"]),
    ("deep-nesting", "run", DEEP, [], 2, ["s.yaml", "nesting"]),
    ("alias-bomb", "run", BOMB, [], 2, ["s.yaml", "aliases"]),
    ("recursive-alias", "run", "a: &x\n  b: *x\n", [], 2, ["s.yaml", "alias"]),
    ("not-utf8", "run", b"name: \xff\xfe\n", [], 2, ["s.yaml"]),
    (
        "include-missing",
        "run",
        with_(T, "model", {"include": "nope.yaml"}),
        [],
        2,
        ["model.include", "nope.yaml"],
    ),
    (
        "include-not-a-name",
        "run",
        with_(T, "model", {"include": 3}),
        [],
        2,
        ["model.include", "file name"],
    ),
    # --- top-level keys
    ("missing-name", "run", with_(T, "name", None), [], 2, ["name", "missing"]),
    ("bad-name", "run", with_(T, "name", "a b/c"), [], 2, ["name", "matching"]),
    ("unknown-key", "run", with_(T, "colour", "red"), [], 2, ["colour", "unknown key"]),
    ("unknown-kind", "run", with_(T, "kind", "dance"), [], 2, ["kind"]),
    ("missing-kind", "run", with_(T, "kind", None), [], 2, ["kind"]),
    ("schema-version", "run", with_(T, "schema_version", 2), [], 2, ["schema_version"]),
    ("seed-negative", "run", with_(T, "seed", -1), [], 2, ["seed", ">= 0"]),
    ("seed-huge", "run", with_(T, "seed", 2**70), [], 2, ["seed", "<="]),
    ("seed-text", "run", with_(T, "seed", "lucky"), [], 2, ["seed", "integer"]),
    # --- sampling
    ("fs-zero", "run", with_(T, "sim.fs", 0), [], 2, ["sim.fs", "> 0"]),
    ("fs-negative", "run", with_(T, "sim.fs", -5), [], 2, ["sim.fs"]),
    (
        "fs-nan",
        "run",
        "name: x\nkind: hysteresis\nsim: {fs: .nan, duration: 1}\n"
        "model: {type: preisach, n: 3}\ninput: {type: sine, amplitude: 1, frequency: 1}\n",
        [],
        2,
        ["sim.fs", "finite"],
    ),
    ("fs-inf", "run", with_(T, "sim.fs", float("inf")), [], 2, ["sim.fs"]),
    ("duration-zero", "run", with_(T, "sim.duration", 0), [], 2, ["sim.duration"]),
    ("duration-text", "run", with_(T, "sim.duration", "long"), [], 2, ["sim.duration"]),
    ("too-many-samples", "run", with_(T, "sim.duration", 1e9), [], 2, ["sim", "samples"]),
    (
        "more-than-memory",
        "run",
        with_(T, "sim.duration", 99_999.0),
        [],
        2,
        ["sim", "GiB of memory"],
    ),
    # --- hysteresis models
    ("model-type", "run", with_(T, "model.type", "magic"), [], 2, ["model.type"]),
    ("mesh-zero", "run", with_(T, "model.n", 0), [], 2, ["model.n"]),
    ("mesh-huge", "run", with_(T, "model.n", 5000), [], 2, ["model.n"]),
    (
        "mesh-lo-hi",
        "run",
        with_(with_(T, "model.lo", 3.0), "model.hi", 1.0),
        [],
        2,
        ["model", "lo < hi"],
    ),
    ("density-length", "run", with_(T, "model.density", [0.1, 0.2]), [], 2, ["model", "density"]),
    (
        "density-negative",
        "run",
        with_(T, "model.density", [-1.0] * 15),
        [],
        2,
        ["model", "non-negative"],
    ),
    (
        "explicit-partial",
        "run",
        with_(T, "model", {"type": "preisach", "alpha": [1.0]}),
        [],
        2,
        ["model", "missing"],
    ),
    (
        "explicit-beta-above",
        "run",
        with_(T, "model", {"type": "preisach", "alpha": [1.0], "beta": [2.0], "weights": [1.0]}),
        [],
        2,
        ["model", "beta <= alpha"],
    ),
    (
        "kp-lengths",
        "run",
        with_(
            T,
            "model",
            {"type": "kp", "alpha": [1.0], "beta": [0.5, 0.2], "weights": [1.0], "widths": [0.1]},
        ),
        [],
        2,
        ["model", "equal"],
    ),
    (
        "model-from-missing",
        "run",
        with_(T, "model", {"from": "nope.h5"}),
        [],
        2,
        ["model.from", "nope.h5"],
    ),
    # --- signals
    ("signal-type", "run", with_(T, "input.type", "noise"), [], 2, ["input"]),
    ("amplitude-huge", "run", with_(T, "input.amplitude", 1e13), [], 2, ["input.amplitude"]),
    ("frequency-zero", "run", with_(T, "input.frequency", 0), [], 2, ["input.frequency"]),
    ("units-furlongs", "run", with_(T, "input.units", "furlongs"), [], 2, ["input.units"]),
    ("clip-reversed", "run", with_(T, "input.clip", [5.0, 0.0]), [], 2, ["input", "clip"]),
    ("clip-one", "run", with_(T, "input.clip", [5.0]), [], 2, ["input.clip"]),
    ("label-chars", "run", with_(T, "input.label", "a/b c"), [], 2, ["input.label"]),
    (
        "random-sine-range",
        "run",
        with_(
            T,
            "input",
            {
                "type": "random_sine",
                "amplitude_min": 2.0,
                "amplitude_max": 1.0,
                "frequency": 1.0,
                "offset": 2.5,
            },
        ),
        [],
        2,
        ["input", "amplitude_min"],
    ),
    (
        "multi-step-order",
        "run",
        with_(T, "input", {"type": "multi_step", "times": [0.2, 0.1], "levels": [1.0, 2.0]}),
        [],
        2,
        ["input", "increasing"],
    ),
    (
        "product-phases",
        "run",
        with_(
            T,
            "input",
            {"type": "product_sine", "amplitude": 1.0, "frequencies": [1.0, 2.0], "phases": [0.0]},
        ),
        [],
        2,
        ["input", "phases"],
    ),
    (
        "pulse-duty",
        "run",
        with_(T, "input", {"type": "pulse_train", "high": 2.0, "period": 0.1, "duty": 1.5}),
        [],
        2,
        ["input.duty"],
    ),
    (
        "smoothed-range",
        "run",
        with_(T, "input", {"type": "smoothed_random", "low": 3.0, "high": 1.0}),
        [],
        2,
        ["input", "low < high"],
    ),
    (
        "ramp-times",
        "run",
        with_(T, "input", {"type": "ramp", "end": 1.0, "t0": 0.5, "t1": 0.2}),
        [],
        2,
        ["input", "t0 < t1"],
    ),
    # --- tracking
    (
        "window-outside",
        "run",
        with_(I, "window", [46.0, 48.0]),
        [],
        2,
        ["window", "inside the run"],
    ),
    ("window-reversed", "run", with_(I, "window", [0.4, 0.1]), [], 2, ["window"]),
    (
        "delay-fraction",
        "run",
        with_(I, "plant.dynamics", {"delay": 0.00125}),
        [],
        2,
        ["plant.dynamics.delay", "whole number of samples"],
    ),
    ("reference-units", "run", with_(I, "reference.units", "A"), [], 2, ["reference.units", "'m'"]),
    (
        "reference-1e12",
        "run",
        with_(I, "reference", {"type": "sine", "units": "m", "amplitude": 1e12, "frequency": 0.5}),
        [],
        2,
        ["reference", "stroke"],
    ),
    (
        "current-above-rated",
        "run",
        with_(I, "plant.current_limits", [0.0, 6.0]),
        [],
        2,
        ["current_limits"],
    ),
    (
        "current-reversed",
        "run",
        with_(I, "plant.current_limits", [3.0, 1.0]),
        [],
        2,
        ["current_limits"],
    ),
    ("mode", "run", with_(I, "controller.mode", "psychic"), [], 2, ["controller.mode"]),
    ("k-zero", "run", with_(I, "controller.feedforward.K", 0), [], 2, ["controller.feedforward.K"]),
    (
        "substeps-zero",
        "run",
        with_(I, "controller.feedforward.substeps", 0),
        [],
        2,
        ["controller.feedforward.substeps"],
    ),
    (
        "pi-unstable-gains",
        "run",
        with_(I, "controller", {"mode": "feedback", "pi": {"kp": 1e8, "ki": 1e10}}),
        [],
        2,
        ["controller.pi", "unstable", "phase margin"],
    ),
    (
        "pi-unstable-design",
        "run",
        with_(I, "controller.pi", {"bandwidth": 1000.0}),
        [],
        2,
        ["unstable"],
    ),
    (
        "pi-margin-range",
        "run",
        with_(I, "controller.pi", {"phase_margin_deg": 200}),
        [],
        2,
        ["controller.pi"],
    ),
    (
        "dynamics-improper",
        "run",
        with_(I, "plant.dynamics", {"num": [1.0, 2.0, 3.0], "den": [1.0, 2.0]}),
        [],
        2,
        ["plant.dynamics", "improper"],
    ),
    (
        "dynamics-leading-zero",
        "run",
        with_(I, "plant.dynamics", {"den": [0.0, 1.0, 2.0]}),
        [],
        2,
        ["plant.dynamics", "leading"],
    ),
    (
        "dynamics-order-3",
        "run",
        with_(I, "plant.dynamics", {"den": [1.0, 2.0, 3.0, 4.0]}),
        [],
        2,
        ["plant.dynamics.den"],
    ),
    (
        "sensor-noise-negative",
        "run",
        with_(I, "sensor.noise_std", -1e-6),
        [],
        2,
        ["sensor.noise_std"],
    ),
    # --- identification
    ("method", "run", with_(S, "identifier.method", "guess"), [], 2, ["identifier.method"]),
    ("ident-mesh-zero", "run", with_(S, "identifier.mesh.n", 0), [], 2, ["identifier.mesh.n"]),
    (
        "ident-other-method-key",
        "run",
        with_(S, "identifier.cd_steps", 2),
        [],
        2,
        ["identifier.cd_steps", "unknown key"],
    ),
    (
        "ident-kp-mesh",
        "run",
        with_(S, "identifier", {"method": "kp", "mesh": {"n": 5}}),
        [],
        2,
        ["identifier.mesh", "unknown key"],
    ),
    (
        "ident-eps-no-path",
        "run",
        with_(S, "identifier.eps", 1.0),
        [],
        2,
        ["identifier.eps", "path"],
    ),
    ("no-excitation", "run", with_(S, "excitation", []), [], 2, ["excitation"]),
    ("validation-zero", "run", with_(S, "validation.duration", 0), [], 2, ["validation.duration"]),
    (
        "control-no-duration",
        "run",
        with_(
            S,
            "control",
            {
                "controller": {"mode": "feedforward"},
                "reference": {"type": "sine", "units": "m", "amplitude": 1e-4, "frequency": 1},
            },
        ),
        [],
        2,
        ["identifier.duration"],
    ),
    (
        "control-too-long",
        "run",
        with_(
            with_(S, "identifier.duration", 0.6),
            "control",
            {
                "controller": {"mode": "feedforward"},
                "reference": {"type": "sine", "units": "m", "amplitude": 1e-4, "frequency": 1},
            },
        ),
        [],
        2,
        ["identifier.duration", "< sim.duration"],
    ),
    (
        "control-window",
        "run",
        with_(
            with_(S, "identifier.duration", 0.2),
            "control",
            {
                "controller": {"mode": "feedforward"},
                "window": [0.0, 0.1],
                "reference": {"type": "sine", "units": "m", "amplitude": 1e-4, "frequency": 1},
            },
        ),
        [],
        2,
        ["control.window", "inside"],
    ),
    # --- grids
    ("grid-not-mapping", "run", with_(T, "grid", [1, 2]), [], 2, ["grid"]),
    ("grid-not-list", "run", with_(T, "grid", {"seed": 3}), [], 2, ["grid.seed"]),
    ("grid-empty-list", "run", with_(T, "grid", {"seed": []}), [], 2, ["grid.seed"]),
    ("grid-kind-axis", "run", with_(T, "grid", {"kind": ["tracking"]}), [], 2, ["grid.kind"]),
    (
        "grid-huge",
        "run",
        with_(T, "grid", {f"input.phase{i}": list(range(10)) for i in range(8)}),
        [],
        2,
        ["grid", "points"],
    ),
    (
        "grid-bad-point",
        "run",
        with_(T, "grid", {"model.n": [5, 0]}),
        [],
        2,
        ["model.n", "grid key"],
    ),
    # --- --set
    ("set-no-equals", "run", T, ["--set", "sim.fs"], 2, ["--set", "key.path=value"]),
    ("set-empty-key", "run", T, ["--set", "=3"], 2, ["--set"]),
    ("set-bad-yaml", "run", T, ["--set", "sim.fs=[1,"], 2, ["sim.fs", "YAML"]),
    ("set-unknown-key", "run", T, ["--set", "sim.speed=3"], 2, ["sim.speed", "--set"]),
    ("set-bad-value", "run", T, ["--set", "sim.fs=-3"], 2, ["sim.fs", "--set"]),
    (
        "set-index",
        "run",
        with_(T, "input.clip", [0.0, 5.0]),
        ["--set", "input.clip.7=1"],
        2,
        ["input.clip.7", "index"],
    ),
    ("set-through-scalar", "run", T, ["--set", "seed.x=1"], 2, ["seed"]),
    # --- command-line options and the environment
    ("backend", "run", T, ["--backend", "warp"], 2, ["--backend"]),
    ("udp-no-target", "run", I, ["--backend", "udp"], 2, ["--target"]),
    ("udp-bad-target", "run", I, ["--backend", "udp", "--target", "nowhere"], 2, ["nowhere"]),
    # identification runs on hardware now: its current limits are checked before the link
    (
        "udp-identification-limits",
        "run",
        with_(S, "plant.current_limits", [0.0, 6.0]),
        ["--backend", "udp", "--target", "127.0.0.1:9"],
        2,
        ["plant.current_limits"],
    ),
    (
        "ident-limits-reversed",
        "run",
        with_(S, "plant.current_limits", [3.0, 1.0]),
        [],
        2,
        ["current_limits"],
    ),
    ("ident-no-model", "run", with_(S, "model", None), [], 2, ["model", "measurement"]),
    ("timeout-periods", "run", T, ["--timeout-periods", "0"], 2, ["--timeout-periods"]),
    (
        "duration-below-one-period",
        "run",
        with_(T, "sim.duration", 1e-9),
        [],
        2,
        ["sim", "duration", "one sampling period"],
    ),
    ("unknown-option", "run", T, ["--colour", "red"], 2, ["--colour"]),
    ("out-is-a-file", "run", T, ["--out", "{dir}/s.yaml"], 2, ["s.yaml", "directory"]),
    ("out-in-proc", "run", T, ["--out", "/proc/msmctl-out"], 1, ["/proc/msmctl-out"]),
    ("validate-missing", "validate", None, ["{dir}/nope.yaml"], 2, ["nope.yaml"]),
    ("validate-window", "validate", with_(I, "window", [0.0, 9.0]), [], 2, ["window"]),
    ("sweep-workers", "sweep", T, ["--workers", "0"], 2, ["--workers"]),
    ("sweep-scheduler", "sweep", T, ["--scheduler", "nonsense"], 2, ["--scheduler"]),
    ("sweep-out-proc", "sweep", T, ["--out", "/proc/msmctl-out"], 1, ["/proc/msmctl-out"]),
    ("sweep-k-bad-k", "sweep-k", I, ["--k", "lots"], 2, ["--k"]),
    ("sweep-k-negative", "sweep-k", I, ["--k", "-1,2"], 2, ["--k"]),
    ("sweep-k-duplicate", "sweep-k", I, ["--k", "1e5,1e5"], 2, ["--k", "twice"]),
    ("sweep-k-no-feedforward", "sweep-k", T, ["--k", "1e5,1e6"], 2, ["kind"]),
    # sweep-k checks what run checks (it did only validation before)
    (
        "sweep-k-beyond-stroke",
        "sweep-k",
        with_(I, "reference", {"type": "sine", "units": "m", "amplitude": 1e12, "frequency": 0.5}),
        ["--k", "1e5"],
        2,
        ["reference", "stroke"],
    ),
    (
        "sweep-k-pi-unstable",
        "sweep-k",
        with_(I, "controller", {"mode": "both", "pi": {"kp": 1e8, "ki": 1e10}}),
        ["--k", "1e5,1e6"],
        2,
        ["unstable", "phase margin"],
    ),
    ("sweep-k-out-file", "sweep-k", I, ["--k", "1e5", "--out", "{dir}/s.yaml"], 2, ["directory"]),
    (
        "design-pi-unstable",
        "design-pi",
        None,
        ["--bandwidth", "1000"],
        2,
        ["unstable", "phase margin"],
    ),
    ("design-pi-negative", "design-pi", None, ["--bandwidth", "-1"], 2, ["bandwidth"]),
    (
        "design-pi-plant-missing",
        "design-pi",
        None,
        ["--plant", "{dir}/nope.yaml"],
        2,
        ["nope.yaml"],
    ),
    ("target-runs-zero", "target", None, ["--runs", "0"], 2, ["--runs"]),
    ("target-runs-negative", "target", None, ["--runs", "-1"], 2, ["--runs"]),
    ("target-bind", "target", None, ["--bind", "nowhere"], 2, ["nowhere"]),
    (
        "target-key-file-proc",
        "target",
        None,
        ["--key-file", "/proc/msmctl-nope/k"],
        1,
        ["--key-file", "/proc/msmctl-nope"],
    ),
    (
        "reproduce-udp-only-none",
        "reproduce",
        None,
        ["--backend", "udp", "--only", "nope*", "--out", "{out}"],
        2,
        ["experiments/thesis/hardware", "nope*"],
    ),
    ("report-missing", "report", None, ["{dir}/nope"], 2, ["nope", "directory"]),
    ("report-format", "report", None, ["{dir}", "--format", "pdf"], 2, ["--format"]),
    ("command", "frobnicate", None, [], 2, ["frobnicate"]),
]


def test_there_are_at_least_80_cases():
    assert len(CASES) >= 80
    assert len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gives_one_line_and_the_right_exit(case, cli, tmp_path):
    _, command, spec, extra, code, fragments = case
    out = tmp_path / "out"
    args = [command] if command != "frobnicate" else ["frobnicate"]
    if spec is not None:
        path = tmp_path / "s.yaml"
        if isinstance(spec, bytes):
            path.write_bytes(spec)
        else:
            write_yaml(path, spec)
        args.append(str(path))
    args += [a.replace("{dir}", str(tmp_path)).replace("{out}", str(out)) for a in extra]
    if command in ("run", "sweep", "sweep-k") and "--out" not in extra:
        args += ["--out", str(out)]
    res = cli(*args)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.exit_code == code, (res.exit_code, res.stderr, res.stdout)
    assert "Traceback" not in res.stderr + res.stdout
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("msmctl: error: "), lines
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    if out.exists():
        assert not list(Path(out).rglob("*.h5")), "a run file was written"
