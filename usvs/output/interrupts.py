"""Sections of code a signal must not cut in half.

The command line turns SIGINT, SIGTERM and SIGHUP into an exception raised wherever the main thread happens to
be (`usvs.run`). Raised in the middle of the recorder's column send, it left the buffer half sent and not
emptied, and closing the recording sent those rows a second time. Inside `uninterrupted()` such an
interruption is held and raised when the outermost section ends; `interrupt` is what the signal handler calls.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

_depth = 0
_held: BaseException | None = None


@contextmanager
def uninterrupted() -> Iterator[None]:
    """Run the block whole: an interruption arriving inside it is raised once the outermost block ends (and not
    at all when the block itself raised: that exception goes on, the interruption stays held for the next
    section's end or is dropped with the process)."""
    global _depth, _held
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
    if _depth == 0 and _held is not None:
        held, _held = _held, None
        raise held


def interrupt(exc: BaseException) -> None:
    """Raise `exc` now, or hold it until the current `uninterrupted` section ends."""
    global _held
    if _depth:
        _held = exc
        return
    raise exc
