"""The protocol clock with standing rests between blocks (exo_cli.run.cues): the compiled per-tick
functions agree with the vectorised schedule, the cycle index counts on across blocks, rests
and the lead-in/out are cycle -1 and phase -1, and the cue list announces every phase change
and rest at the tick the clock places it."""

from __future__ import annotations

import numpy as np
import pytest

from exo_cli.errors import ConfigError
from exo_cli.protocol.schema import TimingConfig
from exo_cli.run.cues import clock_params, cue_at, cue_list, cue_schedule, rest_at

TIMINGS = [
    TimingConfig(cycles=3),
    TimingConfig(cycles=7, block_cycles=3, rest_s=10.0),
    TimingConfig(cycles=6, block_cycles=3, rest_s=6.5),  # the last block is full: no rest after it
    TimingConfig(cycles=4, block_cycles=1, rest_s=7.25, rate_hz=500.0, flexion_s=3.0, extension_s=3.5),
    TimingConfig(cycles=2, block_cycles=5, rest_s=8.0),  # one block only: no rest
]


@pytest.mark.parametrize("timing", TIMINGS)
def test_per_tick_clock_equals_the_schedule(timing: TimingConfig) -> None:
    clock = clock_params(timing)
    cycle, phase = cue_schedule(timing)
    got = np.array([cue_at(k, clock) for k in range(timing.n_ticks)])
    assert np.array_equal(got[:, 0], cycle) and np.array_equal(got[:, 1], phase)
    # every cycle index once, in order, across the blocks
    seen = cycle[cycle >= 0]
    assert np.array_equal(np.unique(seen), np.arange(timing.cycles))
    assert np.all(np.diff(seen) >= 0)
    assert np.all(phase[cycle < 0] == -1)


@pytest.mark.parametrize("timing", TIMINGS)
def test_rests_lie_between_blocks(timing: TimingConfig) -> None:
    clock = clock_params(timing)
    cycle, _ = cue_schedule(timing)
    rate = timing.rate_hz
    rests = np.array([rest_at(k, clock)[0] for k in range(timing.n_ticks)])
    assert set(np.unique(rests)) == {-1, *range(timing.n_rests)}
    assert timing.n_rests == (max(timing.cycles - 1, 0) // timing.block_cycles if timing.block_cycles else 0)
    assert np.all(cycle[rests >= 0] == -1)
    for j in range(timing.n_rests):
        ticks = np.flatnonzero(rests == j)
        assert ticks.size == pytest.approx(timing.rest_s * rate, abs=1)
        # the rest starts where block j ends and the next block starts as it ends
        assert cycle[ticks[0] - 1] == (j + 1) * timing.block_cycles - 1
        assert cycle[ticks[-1] + 1] == (j + 1) * timing.block_cycles
        assert rest_at(int(ticks[0]), clock)[1] == pytest.approx(0.0, abs=1.0 / rate)
        assert rest_at(int(ticks[-1]), clock)[1] == pytest.approx(timing.rest_s - 1.0 / rate, abs=1.0 / rate)
    # the whole trial: lead-in, cycles, rests, lead-out
    expected = timing.lead_in_s + timing.cycles * timing.cycle_s + timing.n_rests * timing.rest_s + timing.lead_out_s
    assert timing.duration_s == pytest.approx(expected)


@pytest.mark.parametrize("timing", TIMINGS)
def test_cue_list_matches_the_clock(timing: TimingConfig) -> None:
    clock = clock_params(timing)
    cues = cue_list(timing)
    ticks = [t for t, _ in cues]
    assert ticks == sorted(ticks)
    bends = [t for t, text in cues if text.endswith("bend forward")]
    ups = [t for t, text in cues if text.endswith("straighten up")]
    assert len(bends) == len(ups) == timing.cycles
    for c, (b, u) in enumerate(zip(bends, ups, strict=True)):
        assert cue_at(b, clock) == (c, 0) and cue_at(b - 1, clock)[0] != c
        assert cue_at(u, clock) == (c, 1) and cue_at(u - 1, clock) == (c, 0)
    rests = [t for t, text in cues if text.startswith("rest ")]
    assert len(rests) == timing.n_rests
    for j, t in enumerate(rests):
        assert rest_at(t, clock)[0] == j and rest_at(t - 1, clock)[0] == -1
    assert sum("re-zero done" in text for _, text in cues) == timing.n_rests
    assert cues[-1][1].startswith("last cycle done") and cue_at(cues[-1][0], clock) == (-1, -1)


def test_the_rig_plant_leaves_the_cues_to_the_run_layer() -> None:
    """The subject's cues are told by the run layer (SessionOptions.cue, CueSpeaker), whatever
    the plant: the rig plant neither schedules nor tells them."""
    import inspect

    from exo_cli.rig import plant as rig_plant

    assert "cue" not in inspect.signature(rig_plant.RigPlant).parameters
    assert not hasattr(rig_plant, "cue_list") and not hasattr(rig_plant, "stderr_cue")


@pytest.mark.parametrize(
    ("keys", "words"),
    [
        ({"block_cycles": 5}, "go together"),
        ({"rest_s": 10.0}, "go together"),
        ({"block_cycles": 5, "rest_s": 3.0}, "at least 6.5 s"),
    ],
)
def test_rest_keys_are_validated(keys: dict[str, float], words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        TimingConfig(cycles=20, **keys)  # type: ignore[arg-type]


def test_no_rests_by_default_keeps_the_papers_timeline() -> None:
    t = TimingConfig()
    assert not t.has_rests and t.n_rests == 0
    assert t.cue_times_s() == pytest.approx([2.0 + 8.0 * c for c in range(11)])
    assert t.duration_s == pytest.approx(83.0)


def _wait_for(cond, timeout_s: float = 5.0) -> bool:
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.002)
    return False


def test_the_speaker_tells_each_cue_once_in_order_from_its_own_thread() -> None:
    """The loop's tick only hands the cue over; the speaker's thread tells it, once, in order,
    when its tick has come and not before; close tells what is due and ends the thread."""
    import threading

    from exo_cli.run.cues import CueSpeaker

    timing = TimingConfig(cycles=2, block_cycles=1, rest_s=7.0)
    cues = cue_list(timing)
    told: list[str] = []
    threads: set[int] = set()

    def fn(text: str) -> None:
        told.append(text)
        threads.add(threading.get_ident())

    sp = CueSpeaker(timing, fn)
    sp.start()
    sp.tick(0)
    assert _wait_for(lambda: told == [cues[0][1]])
    sp.tick(cues[1][0] - 1)  # a tick before the next cue's: nothing more
    sp.tick(cues[1][0] - 1)
    assert not _wait_for(lambda: len(told) > 1, timeout_s=0.05)
    sp.tick(cues[3][0])  # several cues due at once (a late tick): all of them, in order
    assert _wait_for(lambda: told == [c[1] for c in cues[:4]])
    sp.tick(cues[-1][0])
    sp.close()
    assert told == [c[1] for c in cues] and sp.told == len(cues)
    assert threads and threading.get_ident() not in threads


def test_a_cue_that_fails_to_be_told_does_not_stop_the_next() -> None:
    from exo_cli.run.cues import CueSpeaker

    timing = TimingConfig(cycles=1)
    told: list[str] = []

    def fn(text: str) -> None:
        if not told:
            told.append("failed")
            raise OSError("the terminal went away")
        told.append(text)

    sp = CueSpeaker(timing, fn)
    sp.start()
    for k in range(timing.n_ticks):
        sp.tick(k)
    sp.close()
    assert told == ["failed"] + [c[1] for c in cue_list(timing)[1:]]
