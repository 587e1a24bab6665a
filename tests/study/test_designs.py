"""Counterbalancing: Williams sequences put every condition at every position and after every
other condition equally often (Williams 1949); the Latin square balances positions only."""

from __future__ import annotations

import numpy as np
import pytest

from exo_cli.study.designs import carryover_counts, latin, random_order, williams


@pytest.mark.parametrize("n", [3, 4, 5])
def test_williams_balances_position_and_predecessor(n: int) -> None:
    seqs = williams(n)
    assert len(seqs) == (2 * n if n % 2 else n)
    assert all(sorted(s) == list(range(n)) for s in seqs)
    pos, after = carryover_counts(seqs, n)
    # each condition equally often at each position
    assert np.all(pos == len(seqs) // n)
    # each condition directly after each other condition equally often, never after itself
    off = after[~np.eye(n, dtype=bool)]
    assert np.all(off == off[0]) and off[0] > 0
    assert np.all(np.diag(after) == 0)


@pytest.mark.parametrize("n", [3, 5])
def test_one_square_is_not_enough_for_odd_n(n: int) -> None:
    """Why 2n sequences for odd n: the first n alone leave the carry-over unbalanced."""
    _, after = carryover_counts(williams(n)[:n], n)
    off = after[~np.eye(n, dtype=bool)]
    assert off.min() != off.max()


@pytest.mark.parametrize("n", [3, 4, 5])
def test_latin_balances_position_only(n: int) -> None:
    pos, _ = carryover_counts(latin(n), n)
    assert np.all(pos == 1)


def test_random_order_is_seeded_per_subject() -> None:
    a = random_order(4, 7, "P01", 1)
    assert a == random_order(4, 7, "P01", 1)
    assert sorted(a) == [0, 1, 2, 3]
    draws = {tuple(random_order(4, 7, f"P{i:02d}", 1)) for i in range(20)}
    assert len(draws) > 5
