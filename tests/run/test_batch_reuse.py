"""run_batch(reuse_buffer=True), as a sweep's worker runs batch after batch in one sample buffer
(exo_cli/run/batch_memory.py): each batch's trials are the same, bit for bit, as in a fresh
buffer, and so are their analyses (a longer batch's rows left in the buffer are never read: a
variant the supervisor stops mid-trial ends where it stopped); a smaller batch runs in the first
rows of the kept buffer; the trials are copies, so a later batch changes no sample of a trial
still held."""

from __future__ import annotations

import json
import tomllib
import weakref
from pathlib import Path

import numpy as np

from exo_cli.analysis import analyze_trials
from exo_cli.protocol.load import protocol_from_table
from exo_cli.run import batch_memory as M
from exo_cli.run.batch import Variant, run_batch
from exo_cli.trial.reader import Trial

PROTOCOL = Path(__file__).resolve().parents[2] / "protocols" / "stoop-8s.toml"


def _variants(seeds: tuple[int, ...], angle_max: float | None = None) -> list[Variant]:
    table = tomllib.loads(PROTOCOL.read_text(encoding="utf-8"))
    table["timing"]["cycles"] = 1
    if angle_max is not None:
        table["safety"]["trunk_angle_max_rad"] = angle_max  # the deeper bends cross it
    proto = protocol_from_table(table, "", PROTOCOL)
    return [Variant(proto, s, seed) for s in proto.subjects for seed in seeds]


def _same(a: list[Trial], b: list[Trial]) -> None:
    for x, y in zip(a, b, strict=True):
        assert x.attrs["status"] == y.attrs["status"] and x.events == y.events
        assert set(x.signals) == set(y.signals)
        for name in x.signals:
            assert x.signals[name].tobytes() == y.signals[name].tobytes(), name


def test_batches_in_one_buffer_are_the_same_as_in_fresh_ones() -> None:
    first = _variants((0, 1))  # every variant runs the whole trial
    stops = _variants((5, 6), angle_max=1.9)  # the same shape; some are stopped by the supervisor
    small = _variants((8,), angle_max=1.9)  # fewer variants: the kept buffer's first rows
    a = run_batch(first, reuse_buffer=True)
    buffer = weakref.ref(M._BUFFER[0].data["signals"])
    kept = [{k: v.copy() for k, v in t.signals.items()} for t in a]
    b = run_batch(stops, reuse_buffer=True)
    assert M._BUFFER[0].data["signals"] is buffer()  # the same buffer ran the second batch
    c = run_batch(small, reuse_buffer=True)
    assert M._BUFFER[0].data["signals"] is buffer()
    assert {t.attrs["status"] for t in b} == {"complete", "aborted"}, "the limit was meant to stop some"
    assert any(t.signals["time"].size < a[0].signals["time"].size for t in b)
    for t, before in zip(a, kept, strict=True):  # the later batches changed none of the first's samples
        for k, v in before.items():
            assert t.signals[k].tobytes() == v.tobytes()
            assert not np.shares_memory(t.signals[k], buffer())
    fresh_b = run_batch(stops)
    assert not M._BUFFER  # a call without reuse frees the kept buffer
    _same(a, run_batch(first))
    _same(b, fresh_b)
    _same_analysis(b, fresh_b)
    _same(c, run_batch(small))


def _same_analysis(a: list[Trial], b: list[Trial]) -> None:
    """exo analyze's numbers of each trial."""
    for x, y in zip(a, b, strict=True):
        ax, ay = analyze_trials([x], engine="numpy"), analyze_trials([y], engine="numpy")
        assert json.dumps(ax["files"], sort_keys=True, default=str) == json.dumps(
            ay["files"], sort_keys=True, default=str
        )
