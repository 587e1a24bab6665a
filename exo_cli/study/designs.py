"""Orders of conditions (design/study.md "The plan"): pure functions of the number of conditions.

- Williams: a Latin square balanced for first-order carry-over: every condition follows every
  other equally often (Williams, E. J. 1949, "Experimental designs balanced for the estimation of
  residual effects of treatments", Aust. J. Sci. Res. A 2:149-168). For even n the n rows of the
  square; for odd n no single square balances carry-over, so the square and its mirror image
  (2n sequences) together do.
- Latin: the cyclic Latin square (each condition once at each position; carry-over not balanced).
- Random: each subject's order a seeded random permutation.
- Fixed: the order of the file, for every subject.
"""

from __future__ import annotations

import hashlib
import itertools

import numpy as np


def williams(n: int) -> list[list[int]]:
    """Williams' sequences for ``n`` conditions (n for even n, 2n for odd n)."""
    if n < 1:
        raise ValueError("at least one condition")
    # first row 0, 1, n-1, 2, n-2, ...: its successive differences are all different mod n
    first = [0]
    lo, hi = 1, n - 1
    take_lo = True
    while len(first) < n:
        if take_lo:
            first.append(lo)
            lo += 1
        else:
            first.append(hi)
            hi -= 1
        take_lo = not take_lo
    rows = [[(c + i) % n for c in first] for i in range(n)]
    if n % 2 == 1 and n > 1:
        rows += [list(reversed(r)) for r in rows]
    return rows


def latin(n: int) -> list[list[int]]:
    """The cyclic Latin square: row i is i, i+1, ... (mod n)."""
    return [[(i + j) % n for j in range(n)] for i in range(n)]


def fixed(n: int) -> list[list[int]]:
    return [list(range(n))]


def subject_rng(seed: int, code: str, purpose: str) -> np.random.Generator:
    """A generator that depends on the study's seed, the subject's code and what it draws, only:
    adding a subject or a condition never changes another subject's draw."""
    digest = hashlib.sha256(f"{seed}:{code}:{purpose}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def random_order(n: int, seed: int, code: str, session: int) -> list[int]:
    return [int(i) for i in subject_rng(seed, code, f"order:{session}").permutation(n)]


def sequences(design: str, n: int) -> list[list[int]]:
    """The full set of sequences of a deterministic design (random: none; each subject draws)."""
    if design == "williams":
        return williams(n)
    if design == "latin":
        return latin(n)
    if design == "fixed":
        return fixed(n)
    raise ValueError(design)


def carryover_counts(seqs: list[list[int]], n: int) -> tuple[np.ndarray, np.ndarray]:
    """(position counts n x n: condition x position; predecessor counts n x n: [a, b] = how
    often b directly follows a) over ``seqs``: what counterbalancing balances."""
    pos = np.zeros((n, n), dtype=int)
    after = np.zeros((n, n), dtype=int)
    for s in seqs:
        for p, c in enumerate(s):
            pos[c, p] += 1
        for a, b in itertools.pairwise(s):
            after[a, b] += 1
    return pos, after
