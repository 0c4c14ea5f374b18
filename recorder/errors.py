"""The one exception root of ``recorder``; each subclass builds its own one-line message."""

from __future__ import annotations

from pathlib import Path


class RecorderError(Exception):
    """Root of every error raised by the recorder and the log format."""


class UnwritableOutput(RecorderError):
    def __init__(self, path: Path | str, reason: str) -> None:
        self.path = str(path)
        super().__init__(f"cannot write {self.path}: {reason}")


class WriteFailed(RecorderError, OSError):
    """Writing a log failed part way (a full disk, a vanished drive): what was written before stays
    readable up to the last whole chunk. An ``OSError`` too."""

    def __init__(self, path: Path | str, reason: str) -> None:
        self.path = str(path)
        RecorderError.__init__(self, f"writing {self.path} failed: {reason}")


class UnreadableLog(RecorderError):
    """A log that could not be read at all, or no longer (it went away part way)."""

    def __init__(self, path: Path | str, reason: str) -> None:
        self.path = str(path)
        super().__init__(f"cannot read {self.path}: {reason}")


class BadCalibration(RecorderError, ValueError):
    def __init__(self, path: Path | str, reason: str) -> None:
        self.path = str(path)
        super().__init__(f"calibration {self.path}: {reason}")


class LogFormatError(RecorderError, ValueError):
    """A message or file does not follow the rovlog log format."""

    def __init__(self, where: str, reason: str) -> None:
        self.where = where
        super().__init__(f"{where}: {reason}")


class IncompatibleLogVersion(RecorderError):
    def __init__(self, path: Path | str, found: str, supported: int) -> None:
        self.path = str(path)
        self.found = found
        self.supported = supported
        super().__init__(
            f"{self.path}: log format version {found} is newer than this rovlog reads "
            f"(version {supported}); upgrade rovlog to read it"
        )


class NotAnMcapFile(RecorderError):
    def __init__(self, path: Path | str, reason: str) -> None:
        self.path = str(path)
        super().__init__(f"{self.path}: not an MCAP file ({reason})")
