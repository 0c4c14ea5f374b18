"""The one exception root of ``hwlink``; each subclass builds its own message."""

from __future__ import annotations


class HwlinkError(Exception):
    """Root of every error raised by hwlink."""


class EncodeError(HwlinkError, ValueError):
    """A message field is outside what the wire format can carry."""

    def __init__(self, message_type: str, field: str, value: object, allowed: str) -> None:
        self.message_type = message_type
        self.field = field
        self.value = value
        super().__init__(f"{message_type}.{field}={value!r} is out of range ({allowed})")


class DecodeError(HwlinkError, ValueError):
    """A single frame given to a strict decoder is malformed (stream parsers never raise this)."""

    def __init__(self, what: str, offset: int, reason: str) -> None:
        self.what = what
        self.offset = offset
        self.reason = reason
        super().__init__(f"{what}: byte {offset}: {reason}")


class LinkError(HwlinkError):
    """The serial link could not be opened or used."""

    def __init__(self, url: str, reason: str) -> None:
        self.url = url
        self.reason = reason
        super().__init__(f"link {url}: {reason}")
