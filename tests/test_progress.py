"""tsfuzzy/progress.py: one summary line per batch when the output is not a terminal, a bar otherwise."""
from __future__ import annotations

import io
import re

import pytest

from tsfuzzy import progress


def test_not_a_terminal_gets_one_summary_line_per_batch(capsys):
    with progress.batch("tuning pd (grid)", 3, indent="    ") as p:
        for done in (1, 2, 3):
            p(done)
    out, err = capsys.readouterr()
    assert re.fullmatch(r"    tuning pd \(grid\): 3/3 runs, \d+\.\d s\n", out), out
    assert err == ""


def test_a_failed_batch_says_where_it_stopped_and_an_empty_one_says_nothing(capsys):
    with pytest.raises(RuntimeError):
        with progress.batch("robustness", 5) as p:
            p(2)
            raise RuntimeError("boom")
    with progress.batch("nothing", 0):
        pass
    out = capsys.readouterr().out
    assert re.fullmatch(r"robustness: 2/5 runs, stopped after \d+\.\d s\n", out), out


@pytest.mark.parametrize("mode, tty, bar", [("auto", False, False), ("auto", True, True), ("lines", True, False),
                                            ("bar", False, True)])
def test_the_form_follows_the_terminal_and_the_environment(monkeypatch, mode, tty, bar):
    class Stream(io.StringIO):
        def isatty(self):
            return tty

    monkeypatch.setenv(progress.ENV, mode)
    monkeypatch.setenv("TERM", "xterm")
    monkeypatch.setattr("sys.stdout", Stream())
    monkeypatch.setattr("sys.stderr", Stream())
    assert progress.interactive() is bar


def test_a_bar_is_drawn_on_stderr_and_erased_without_a_summary(monkeypatch):
    out, err = io.StringIO(), io.StringIO()
    monkeypatch.setattr("sys.stdout", out)
    monkeypatch.setattr("sys.stderr", err)
    with progress.batch("Monte Carlo", 4, bar=True) as p:
        for done in range(1, 5):
            p(done)
    assert out.getvalue() == ""
    drawn = err.getvalue()
    assert "Monte Carlo: 0/4 runs" in drawn and drawn.endswith("\r"), repr(drawn)  # drawn, then erased


def test_a_group_of_batches_gives_one_summary_line(capsys, monkeypatch):
    monkeypatch.setenv(progress.ENV, "lines")
    with progress.group("tuning pd (scenario)", indent="    "):
        for total in (54, 8, 6):
            with progress.batch("tuning pd (scenario) (step 2)", total) as p:
                p(total)
    with progress.batch("robustness", 13, indent="    ") as p:
        p(13)
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2, out
    assert re.fullmatch(r"    tuning pd \(scenario\): 68 runs in 3 batches, \d+\.\d s", out[0]), out
    assert re.fullmatch(r"    robustness: 13/13 runs, \d+\.\d s", out[1]), out
