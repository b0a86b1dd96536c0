"""Runs the example controllers of docs/fuzzy.md, so the documentation stays true."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "fuzzy.md").read_text(), re.S)


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_doc_example_runs(index, capsys):
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        exec(compile(BLOCKS[index], f"docs/fuzzy.md block {index}", "exec"), {})
    finally:
        os.chdir(cwd)


def test_there_are_examples():
    assert len(BLOCKS) >= 2


def test_tipping_error_message_is_clear(tmp_path):
    from pneurob.agents.fusion.fuzzy import FuzzyError
    from pneurob.agents.fusion.rulefile import load_system

    text = (ROOT / "docs" / "examples" / "tipping.toml").read_text()
    bad = tmp_path / "tipping.toml"
    bad.write_text(text.replace("IF service IS good", "IF service IS rude"))
    with pytest.raises(FuzzyError, match=r"tipping.toml.*no term 'rude'.*'poor'"):
        load_system(bad)
    bad.write_text(text.replace("triangle = [2.0, 5.0, 8.0]", "triangle = [2.0, 5.0]"))
    with pytest.raises(FuzzyError, match=r"sets\.quality\.good\.triangle: expected 3 numbers"):
        load_system(bad)
    bad.write_text(text.replace("gaussian = [10.0, 2.5]", "gaussian = [10.0, -2.5]"))
    with pytest.raises(FuzzyError, match=r"delicious.*sigma must be finite and > 0"):
        load_system(bad)
    bad.write_text(text.replace('universe = [0.0, 30.0]', 'universe = [30.0, 0.0]'))
    with pytest.raises(FuzzyError, match=r"universe must be finite lo < hi"):
        load_system(bad)
    bad.write_text(text.replace('aggregation = "max"', 'aggregation = "mean"'))
    with pytest.raises(FuzzyError, match=r"aggregation must be 'sum' or 'max'"):
        load_system(bad)
    bad.write_text("aggregation = 'sum'\nfoo = 1\n")
    with pytest.raises(FuzzyError, match=r"unknown top-level keys \['foo'\]"):
        load_system(bad)
