"""The software version that every log rovlog writes names in its metadata (``software_version``).

It lives here, at the lowest layer that writes logs, so that the replay can name it without importing the
command line; the source commit (``git_commit``) is the command line's own (:mod:`rovlog.version`), taken
once per run, never by library code."""

from __future__ import annotations

from importlib import metadata


def software_version() -> str:
    """The installed ``rovlog`` distribution's version; ``0+unknown`` when it is not installed (a bare checkout)."""
    try:
        return metadata.version("rovlog")
    except metadata.PackageNotFoundError:
        return "0+unknown"
