"""benchmarks.timing's interleaved rounds: the calls alternate round by round, each round's calls
are counted into its time, and the paired ratio is the median of the rounds' ratios."""

import statistics

import numpy as np
import pytest

from benchmarks.timing import paired_ratio, time_interleaved


def test_interleaved_rounds_alternate_between_the_calls():
    log = []
    calls = [lambda name=name: log.append(name) for name in "abc"]
    results = time_interleaved(calls, rounds=3, min_round_seconds=0.0)
    # one sizing call each, then three rounds of one call each, in turn
    assert "".join(log) == "abc" + "abc" * 3
    assert [len(r["rounds"]) for r in results] == [3, 3, 3]
    for r in results:
        assert r["best"] == min(r["rounds"]) and r["median"] == statistics.median(r["rounds"])


def test_paired_ratio_is_the_median_of_the_rounds_ratios():
    rounds, baseline = [2.0, 3.0, 10.0, 4.0, 5.0], [1.0, 2.0, 1.0, 4.0, 3.0]
    expected = np.median(np.array(rounds) / np.array(baseline))  # 2, 1.5, 10, 1, 5/3
    assert paired_ratio(rounds, baseline) == pytest.approx(expected) == pytest.approx(5 / 3)
    # not the ratio of the medians (4 / 2), which a drift between the two calls' rounds would enter
    assert paired_ratio(rounds, baseline) != statistics.median(rounds) / statistics.median(baseline)


def test_paired_ratio_refuses_rounds_that_do_not_pair():
    with pytest.raises(ValueError, match="as many"):
        paired_ratio([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="at least one"):
        paired_ratio([], [])
