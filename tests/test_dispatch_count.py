"""benchmarks/dispatch_count.py: the operators one update dispatches, a count that is the same
on every run (docs/performance.md records the paper preset's)."""
from __future__ import annotations

from benchmarks.dispatch_count import count_update


def test_an_updates_operators_are_counted_the_same_every_time():
    first, again = (count_update("dreaming", preset="smoke", batch=3, length=8, device="cpu") for _ in range(2))
    assert first["operators"] == again["operators"] > 1000
    assert 0 < first["views"] < first["operators"]
    assert first["operators_without_views"] == first["operators"] - first["views"]
    assert "aten.addmm" in first["top"] or "aten.mm" in first["top"]
