"""replay's own exceptions, under one root; each builds its own one-line message."""

from __future__ import annotations


class ReplayError(Exception):
    """The root of the errors replay, compare and view raise themselves."""


class ViewerUnavailable(ReplayError):
    """A Rerun viewer was to be spawned, and none could be."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"cannot spawn a Rerun viewer: {reason} (save the recording to a file instead, "
                         "or give a running viewer's URL)")  # fmt: skip


class ViewerUnreachable(ReplayError):
    """What was recorded for a Rerun viewer could not be delivered to it."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(f"the Rerun viewer could not be reached: {reason} (save the recording to a file "
                         "instead, or check the viewer's URL)")  # fmt: skip
