"""Golden replay expectations for CI: digests of the replayed outputs of the committed golden logs.

``python -m replay.golden --update`` regenerates ``tests/golden/expected.json`` after an intended change;
``python -m replay.golden`` checks (what ``make test`` does through ``tests/replay/test_golden.py``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

from recorder import logformat as lf
from replay.engine import replay

GOLDEN_DIR = Path(__file__).resolve().parents[1] / "tests" / "golden"
EXPECTED = GOLDEN_DIR / "expected.json"


def digests(out: Path) -> dict[str, str]:
    """SHA-256 per output topic of the concatenated message bytes in frame order, and of the whole file."""
    per: dict[str, list[tuple[int, bytes]]] = {t: [] for t in lf.LIVE_OUTPUT_TOPICS}
    for m in lf.iter_log(out, topics=set(lf.LIVE_OUTPUT_TOPICS)):
        per[m.topic].append((m.sequence, m.data))
    d = {t: hashlib.sha256(b"\n".join(x for _, x in sorted(v))).hexdigest() for t, v in per.items()}
    d["file"] = hashlib.sha256(out.read_bytes()).hexdigest()
    d["frames"] = str(len(per[lf.TOPIC_OBSERVATION]))
    return d


def compute() -> dict[str, dict[str, str]]:
    result = {}
    with tempfile.TemporaryDirectory() as tmp:
        for log in sorted(GOLDEN_DIR.glob("*.mcap")):
            out = Path(tmp) / log.name
            replay([log], out)
            result[log.name] = digests(out)
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--update", action="store_true", help="rewrite tests/golden/expected.json")
    args = ap.parse_args()
    got = compute()
    if args.update:
        EXPECTED.write_text(json.dumps(got, indent=2, sort_keys=True) + "\n")
        print(f"wrote {EXPECTED}")
        return 0
    want = json.loads(EXPECTED.read_text())
    if got == want:
        print("golden replay outputs unchanged")
        return 0
    for name in sorted(set(got) | set(want)):
        for k in sorted(set(got.get(name, {})) | set(want.get(name, {}))):
            if got.get(name, {}).get(k) != want.get(name, {}).get(k):
                print(f"{name}: {k} changed: expected {want.get(name, {}).get(k)}, got {got.get(name, {}).get(k)}")
    return 1


if __name__ == "__main__":
    sys.exit(main())
