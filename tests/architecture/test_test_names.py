"""Test files have unique basenames: the test folders are no packages (pytest's rootdir imports), so two
``test_x.py`` in different folders stop the whole collection ("import file mismatch")."""

from __future__ import annotations

from collections import Counter

from helpers import ROOT


def test_every_test_file_has_a_basename_of_its_own() -> None:
    names = Counter(p.name for p in (ROOT / "tests").rglob("test_*.py"))
    assert [n for n, k in names.items() if k > 1] == []
