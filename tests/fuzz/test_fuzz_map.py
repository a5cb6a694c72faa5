"""`map` selectors: a request inside the documented ranges, or a MapSelectorError naming the parameter."""

from __future__ import annotations

from hypothesis import given

from tests.fuzz.surfaces import CI, check_selector, selectors


@CI
@given(selectors())
def test_map_selectors_are_requests_or_rejected(text: str) -> None:
    """Any selector text: res, layers, bbox and format in range with a finite grid, or a MapSelectorError."""
    check_selector(text)
