"""Progress bars: throttled off a terminal, so logs get a few lines, not thousands."""

from __future__ import annotations

import io

import pytest

from scenegym.progress import LOG_INTERVAL, progress, redraw_interval


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _redraws(text: str) -> int:
    return text.count("\r") + text.count("\n")


def test_bars_written_to_a_file_redraw_rarely(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SCENEGYM_PROGRESS_INTERVAL", raising=False)
    log = io.StringIO()
    assert redraw_interval(log) == LOG_INTERVAL and redraw_interval(_Terminal()) < 1.0
    for _ in progress(range(5000), desc="work", file=log):
        pass
    assert 1 <= _redraws(log.getvalue()) <= 4  # the first draw and the final one
    assert "5000/5000" in log.getvalue()
    every = io.StringIO()
    monkeypatch.setenv("SCENEGYM_PROGRESS_INTERVAL", "0")
    for _ in progress(range(300), desc="work", file=every, miniters=1):
        pass
    assert _redraws(every.getvalue()) > 100  # the same bar, unthrottled
    monkeypatch.setenv("SCENEGYM_PROGRESS_INTERVAL", "soon")
    with pytest.raises(ValueError, match="SCENEGYM_PROGRESS_INTERVAL"):
        redraw_interval(log)
