"""The fuzzer itself (``mpeg4face bench --fuzz N``): it is reproducible, it catches a
parser that crashes, hangs or disagrees, and a short run of every parser is clean.  The
long runs (10^5 inputs a parser) belong to the benchmark, not to the test suite."""
from __future__ import annotations

import os
import random
import re

import pytest
from conftest import run_cli
from mpeg4face import fuzz
from mpeg4face.decoder import limits

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_mutations_are_seeded_and_reproducible():
    corpus = fuzz._corpus("fdp-vrml")
    ra, rb = random.Random("7:x"), random.Random("7:x")
    a = [fuzz.mutate(corpus[0], ra, "fdp-vrml", corpus) for _ in range(5)]
    b = [fuzz.mutate(corpus[0], rb, "fdp-vrml", corpus) for _ in range(5)]
    assert a == b and len(set(a)) == 5


@pytest.mark.parametrize("parser", fuzz.PARSERS)
def test_a_short_run_of_every_parser_is_clean(parser):
    row = fuzz.fuzz_parser(parser, 60, seed=3)
    assert row["uncaught"] == 0 and row["slow"] == 0, row["failures"]
    assert row["accepted"] > 0 and row["accepted"] + row["clean errors"] == 60


def test_the_fuzzer_catches_a_crash_a_disagreement_and_slowness(monkeypatch, tmp_path):
    calls = []

    def broken(data, rng):
        calls.append(1)
        if len(calls) == 3:
            raise ZeroDivisionError("planted")
        if len(calls) == 5:
            raise fuzz.Failure("the streaming decoder and the file decoder disagree")
        if len(calls) == 7:
            import time
            time.sleep(fuzz.SLOW_S + 0.05)

    monkeypatch.setitem(fuzz._TARGETS, "fap", broken)
    row = fuzz.fuzz_parser("fap", 8, seed=1, save_dir=str(tmp_path))
    assert row["uncaught"] == 2 and row["slow"] == 1
    assert any("ZeroDivisionError: planted" in f for f in row["failures"])
    saved = sorted(p for p in os.listdir(tmp_path) if p.endswith(".bin"))
    assert len(saved) >= 3                                  # the failing inputs, and the slowest
    assert "disagree" in (tmp_path / "fap-seed1-4.bin.txt").read_text()


def test_bench_fuzz_runs_from_the_command_line(tmp_path):
    proc = run_cli("bench", "--fuzz", "20", "--fuzz-parsers", "fap,obj", "--fuzz-save", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "| fap | 20 |" in proc.stdout and "| obj | 20 |" in proc.stdout
    proc = run_cli("bench", "--fuzz", "5", "--fuzz-parsers", "nope")
    assert proc.returncode == 2 and "unknown parser" in proc.stderr
    bad = tmp_path / "x.bin"
    bad.write_bytes(b"2.1 x 25 1\n" + b" ".join([b"0"] * 68) + b"\n1e300\n")
    proc = run_cli("bench", "--fuzz-replay", "fap", str(bad))
    assert proc.returncode == 0 and "error in" in proc.stdout


def test_the_readme_lists_every_input_limit_with_its_value():
    text = open(os.path.join(ROOT, "README.md"), encoding="utf-8").read()
    table = dict(re.findall(r"^\| `(MAX_[A-Z_]+)` \| ([^|]+) \|", text, re.M))
    table = {k: v.replace(" px", "") for k, v in table.items()}
    names = [n for n in dir(limits) if n.startswith("MAX_")]
    assert sorted(table) == sorted(names)

    def value(cell: str) -> int:
        cell = cell.strip().replace(",", "").replace(" px", "")
        if m := re.fullmatch(r"(\d+) (KiB|MiB|GiB)", cell):
            return int(m[1]) << {"KiB": 10, "MiB": 20, "GiB": 30}[m[2]]
        if m := re.fullmatch(r"2\^(\d+)", cell):
            return 1 << int(m[1])
        if "e" in cell:
            return float(cell)
        return int(cell)

    for name in names:
        assert value(table[name]) == getattr(limits, name), name
