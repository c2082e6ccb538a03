"""The stderr progress bar: drawn on a terminal only, silent otherwise."""

from __future__ import annotations

import io

from dropfilm.progress import ProgressBar, progress_iter


class FakeTTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_bar_draws_on_a_tty_and_clears_its_line():
    s = FakeTTY()
    with ProgressBar(4, "film", stream=s, min_interval_s=0.0) as bar:
        for _ in range(4):
            bar.update()
        assert bar.line().startswith("film [" + "#" * 28 + "] 4/4")
    out = s.getvalue()
    assert out.count("\r") == 5                  # four redraws and the clearing
    assert "2/4" in out and out.endswith("\r\x1b[K")


def test_bar_is_silent_when_quiet_or_not_a_tty():
    for stream, enabled in ((io.StringIO(), True), (FakeTTY(), False)):
        assert list(progress_iter(range(3), label="x", enabled=enabled, stream=stream)) == [0, 1, 2]
        assert stream.getvalue() == ""


def test_bar_throttles_redraws():
    s = FakeTTY()
    with ProgressBar(1000, stream=s, min_interval_s=60.0) as bar:
        for _ in range(1000):
            bar.update()
    assert s.getvalue().count("\r") == 3         # first step, last step, clearing
