"""Software version and source commit, for the metadata of every log rovlog writes."""

from __future__ import annotations

import subprocess
from pathlib import Path

from recorder.version import software_version

__all__ = ("git_commit", "software_version")


def git_commit() -> str:
    """The commit of the source tree rovlog runs from, with ``-dirty`` if it has changes; "" if unknown."""
    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return ""
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True, text=True, timeout=5, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return ""
    return head + ("-dirty" if dirty else "")
