"""CI regression gate: the committed golden dives must replay to the committed output digests.

A change that moves any output fails here. If the change is intended, regenerate the expectations with
``.venv/bin/python -m replay.golden --update`` and commit ``tests/golden/expected.json`` with it.
"""

from __future__ import annotations

import json

from replay.golden import EXPECTED, GOLDEN_DIR, compute


def test_golden_replays_are_unchanged() -> None:
    logs = sorted(GOLDEN_DIR.glob("*.mcap"))
    assert logs, "no golden logs in tests/golden"
    want = json.loads(EXPECTED.read_text())
    got = compute()
    assert set(got) == set(want), "golden logs and expectations disagree: run python -m replay.golden --update"
    for name in sorted(want):
        for key in sorted(want[name]):
            assert got[name][key] == want[name][key], (
                f"{name}: {key} changed — if intended: .venv/bin/python -m replay.golden --update"
            )
