"""benchmarks/_results.py: a benchmark rewrites its own section of RESULTS.md, no other."""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


results = _load("_results")

FILE = """\
# Benchmark results

Intro text.

<!-- bench_a:begin -->
## bench_a.py: old A
old A figures
<!-- bench_a:end -->

Hand-written notes between sections.

<!-- bench_b:begin -->
## bench_b.py: B
B figures, | a | table |
<!-- bench_b:end -->
"""


def test_replace_section_rewrites_only_its_own_section(tmp_path):
    path = tmp_path / "RESULTS.md"
    path.write_text(FILE)
    results.write_section("bench_a", "## bench_a.py: new A\nnew A figures\n", path)
    text = path.read_text()
    assert "new A figures" in text and "old A" not in text
    # everything outside bench_a's markers is byte for byte what it was
    before, after = FILE.split("<!-- bench_a:begin -->"), text.split("<!-- bench_a:begin -->")
    assert before[0] == after[0]
    end = "<!-- bench_a:end -->"
    assert before[1].split(end)[1] == after[1].split(end)[1]
    assert f"<!-- bench_a:begin -->\n## bench_a.py: new A\nnew A figures\n{end}" in text
    # a second write of the same body changes nothing
    results.write_section("bench_a", "## bench_a.py: new A\nnew A figures\n", path)
    assert path.read_text() == text


def test_a_new_section_is_appended_at_the_end(tmp_path):
    text = results.replace_section(FILE, "bench_c", "C figures")
    assert text.startswith(FILE.rstrip("\n"))
    assert text.endswith("<!-- bench_c:begin -->\nC figures\n<!-- bench_c:end -->\n")


def test_a_marker_quoted_in_prose_is_not_a_marker():
    text = FILE.replace(
        "Intro text.",
        "Intro: sections sit between `<!-- bench_a:begin -->` and `<!-- bench_a:end -->`.",
    )
    new = results.replace_section(text, "bench_a", "new A")
    assert new.startswith(text.split("\n\n<!-- bench_a:begin -->")[0])
    assert "old A" not in new


@pytest.mark.parametrize(
    "broken",
    [
        FILE.replace("<!-- bench_a:end -->\n", ""),  # begin without end
        FILE + "<!-- bench_a:begin -->\n",  # two begins
        FILE.replace("<!-- bench_a:begin -->", "<!-- X -->").replace(
            "<!-- bench_b:begin -->", "<!-- bench_a:begin -->"
        ),
    ],
)
def test_damaged_markers_are_refused_not_guessed(broken):
    with pytest.raises(ValueError, match="bench_a"):
        results.replace_section(broken, "bench_a", "new")


def test_the_section_names_its_date_machine_and_command():
    when = dt.datetime(2030, 1, 2, 3, 4, tzinfo=dt.UTC)
    body = results.section(
        "bench_x", "what it measures", "line 1\nline 2\n", when, ["--repeat", "1"]
    )
    assert body.startswith("## bench_x.py: what it measures\n")
    assert "2030-01-02 03:04 UTC" in body
    assert re.search(r"\d+ cores, .*Python \d+\.\d+.*numpy .*numba ", body)
    assert re.search(r"load average [\d.]+ / [\d.]+ / [\d.]+", body)
    assert "$ .venv/bin/python benchmarks/bench_x.py --repeat 1\nline 1\nline 2\n```" in body


def test_recorded_writes_what_was_printed_and_nothing_on_failure(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["bench_a.py", "--write-results"])
    path = tmp_path / "RESULTS.md"
    path.write_text(FILE)
    with pytest.raises(RuntimeError), results.recorded("bench_b", "B", True, path):
        print("half a table")
        raise RuntimeError("the benchmark failed")
    assert path.read_text() == FILE
    with results.recorded("bench_a", "A again", True, path):
        print("| a | 1.0 |")
    text = path.read_text()
    assert "## bench_a.py: A again" in text and "| a | 1.0 |" in text
    assert "B figures" in text and "half a table" not in text
    assert "| a | 1.0 |" in capsys.readouterr().out  # still printed as usual
    with results.recorded("bench_a", "not written", False, path):
        print("not recorded")
    assert path.read_text() == text


def test_every_benchmark_script_has_the_option():
    """Each bench_*.py offers --write-results and writes the section named after it."""
    scripts = sorted((ROOT / "benchmarks").glob("bench_*.py"))
    assert scripts
    for script in scripts:
        src = script.read_text()
        assert "add_results_option(" in src, script.name
        assert re.search(rf"recorded\(\s*\"{script.stem}\"", src), script.name


def test_add_results_option():
    ap = argparse.ArgumentParser()
    results.add_results_option(ap)
    assert ap.parse_args(["--write-results"]).write_results is True
    assert ap.parse_args([]).write_results is False


def test_results_md_sections_are_well_formed():
    text = (ROOT / "benchmarks" / "RESULTS.md").read_text()
    names = re.findall(r"^<!-- ([\w.-]+):begin -->$", text, re.M)
    assert len(names) == len(set(names)) >= 1
    for name in names:  # each parses: one begin, one end, in order
        assert results.replace_section(text, name, "x").count("<!-- ") == text.count("<!-- ")
