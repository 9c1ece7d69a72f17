"""The progress bar's lines: redrawn in place while it runs, one summary line with the phase's
time when it closes."""

import io

from experiments import progress


def test_a_closed_bar_leaves_the_count_and_the_time_since_it_was_made(monkeypatch):
    clock = iter([100.0, 163.25])
    monkeypatch.setattr(progress.time, "perf_counter", lambda: next(clock))
    stream = io.StringIO()
    bar = progress.ProgressBar(30, "keyboard demonstrations collected", stream=stream, width=10)
    bar.update(12, 0.5, "demos")
    bar.update(30, 0.5, "demos")
    bar.close()
    lines = stream.getvalue().split("\r")
    assert lines[1] == "[####......] 12/30 0.50/s  demos  ETA 00:00:36"
    assert lines[2] == ("[##########] 30/30 0.50/s  demos  ETA 00:00:00\n"
                        "30/30 keyboard demonstrations collected in 63.2 s\n")


def test_a_bar_never_updated_or_without_a_unit_closes_without_a_summary():
    stream = io.StringIO()
    progress.ProgressBar(5, "steps", stream=stream).close()
    assert stream.getvalue() == "\n"
    stream = io.StringIO()
    bar = progress.ProgressBar(5, stream=stream, width=5)
    bar.update(5, 1.0)
    bar.close()
    assert stream.getvalue() == "\r[#####] 5/5 1.00/s    ETA 00:00:00\n"
