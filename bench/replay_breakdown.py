"""Where a replayed frame's time goes. Prints figures; asserts nothing.

``.venv/bin/python bench/replay_breakdown.py [--seconds 60]``

The two dives of ``bench/replay.py`` (the vehicle still; the vehicle following the fish), replayed with a
timer around each part of the work: the JPEG decode, the estimator's stages, the end-on fallback, the
tracker, the controller, and the engine's own parts (the output messages and their canonical JSON, the
writer, the frame's compass and depth, the input's SHA-256). What no timer covers is the engine's
reading, ordering and loop, and each layer's own glue. The timers are wrappers put on the functions for
the timed run only; the untimed replay before it gives the real total, and the difference is the timers'
own cost. Then the engine alone (the replay with the pipeline's results from memory and no decode), and
the JPEG decode back to back, between the processing fold's steps, and between a replay's other work:
what the same work costs where it runs.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hwlink.camera_model import NOMINAL_PRO_CAMERA  # noqa: E402
from processing import controller, estimator, gabor, pipeline, scaling, segment, tracker  # noqa: E402
from processing import features as feat  # noqa: E402
from processing.config import CameraModel, RovlogConfig  # noqa: E402
from recorder import logformat as lf  # noqa: E402
from recorder.digest import FileDigest  # noqa: E402
from recorder.writer import LogWriter  # noqa: E402
from replay import engine  # noqa: E402


def _bench_replay() -> Any:
    """bench/replay.py as a module (its dives: ``make_log``), under a name that is not the package's."""
    spec = importlib.util.spec_from_file_location("bench_replay", ROOT / "bench" / "replay.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module

# (label, owner, attribute, depth): each part is timed where its caller looks it up; depth 1 parts are
# inside the depth 0 part above them
PARTS: tuple[tuple[str, Any, str, int], ...] = (
    ("JPEG decode (and the frame's size check)", engine, "_frame_image", 0),
    ("pipeline step (estimator → tracker → controller)", pipeline, "step", 0),
    ("estimator (stages 1–6, end-on fallback)", pipeline, "estimate", 1),
    ("stage 1: 2× downsampling", gabor, "downsample", 2),
    ("stage 1: histogram", scaling, "grey_histogram", 2),
    ("stage 1: the scaling LUT applied", scaling, "apply_lut", 2),
    ("stage 2: Gabor filter", gabor, "response_separable", 2),
    ("stage 3: threshold", segment, "threshold", 2),
    ("stage 4: segmentation", segment, "segment", 2),
    ("stage 5: features", feat, "extract_features", 2),
    ("stage 6: position", estimator, "estimate_position", 2),
    ("end-on fallback (blob)", estimator, "find_blob", 2),
    ("tracker", tracker, "step", 1),
    ("controller", controller, "step", 1),
    ("output messages (dicts and JSON)", engine, "output_messages", 0),
    ("of which canonical JSON text", lf, "canonical_json", 1),
    ("writer", LogWriter, "write", 0),
    ("the frame's compass and depth", engine, "_frame_inputs", 0),
    ("the input's SHA-256, as it is read", FileDigest, "_saw", 0),
    ("the input's SHA-256, its rest at the end", FileDigest, "finish", 0),
)


def _timer(fn: Callable[..., Any], label: str, acc: Counter[str]) -> Callable[..., Any]:
    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[label] += time.perf_counter() - t0

    return timed


def breakdown(log: Path, out: Path) -> tuple[float, float, int, Counter[str]]:
    """(untimed replay s, timed replay s, frames, seconds per part) of one replay of ``log``."""
    engine.replay([log], out)  # warm: kernels loaded, plan built
    t0 = time.perf_counter()
    res = engine.replay([log], out)
    plain = time.perf_counter() - t0
    acc: Counter[str] = Counter()
    saved = [(owner, attr, getattr(owner, attr)) for _, owner, attr, _ in PARTS]
    try:
        for (label, owner, attr, _), (_, _, fn) in zip(PARTS, saved, strict=True):
            setattr(owner, attr, _timer(fn, label, acc))
        t0 = time.perf_counter()
        engine.replay([log], out)
        timed = time.perf_counter() - t0
    finally:
        for owner, attr, fn in saved:
            setattr(owner, attr, fn)
    return plain, timed, res.frames, acc


def engine_alone(log: Path, out: Path, steps: list[Any], rounds: int = 5) -> tuple[float, dict[str, float], int]:
    """(the engine alone s, the JPEG decode's s by where it runs, frames), each the best of ``rounds``. The
    engine alone: the replay with each frame's pipeline result taken from memory (recorded in a replay
    before) and no decode, so that only the reading, ordering, hashing, the frames' compass and depth, the
    output messages and the writer run — checked to write the same bytes. The decode: the frames decoded
    back to back, then timed inside the processing fold alone (``steps``: bench/replay.py's, each frame
    decoded and stepped in turn) and inside a real replay."""
    results: dict[int, Any] = {}
    step, frame_image, decode = pipeline.step, engine._frame_image, lf.decode_grey

    def recording(state: Any, inputs: Any, cfg: Any, camera: Any) -> Any:
        state, outputs = step(state, inputs, cfg, camera)
        results[inputs.frame_seq] = outputs
        return state, outputs

    took = {"engine": float("inf"), "back to back": float("inf"), "in the fold": float("inf"), "in the replay": float("inf")}
    try:
        pipeline.step = recording  # type: ignore[assignment]
        engine.replay([log], out)
        reference = out.read_bytes()
        pipeline.step = lambda state, inputs, cfg, camera: (state, results[inputs.frame_seq])  # type: ignore[assignment]
        engine._frame_image = lambda frame, camera: None  # type: ignore[assignment,return-value]
        for _ in range(rounds):
            t0 = time.perf_counter()
            engine.replay([log], out)
            took["engine"] = min(took["engine"], time.perf_counter() - t0)
        assert out.read_bytes() == reference, "the engine alone wrote other bytes"
    finally:
        pipeline.step, engine._frame_image = step, frame_image  # type: ignore[assignment]
    frames = [m for m in lf.iter_log(log, topics={lf.TOPIC_IMAGE})]
    spent: Counter[str] = Counter()
    timed_decode = _timer(decode, "decode", spent)

    cfg, camera = RovlogConfig(), CameraModel.from_intrinsics(NOMINAL_PRO_CAMERA)
    for _ in range(rounds):  # (interleaved, the best of each)
        t0 = time.perf_counter()
        for m in frames:
            decode(m.schema_name, m.data)
        took["back to back"] = min(took["back to back"], time.perf_counter() - t0)
        spent.clear()
        state = pipeline.initial_state(cfg)
        for m, heading, depth in steps:
            image = timed_decode(m.schema_name, m.data)
            state, _ = step(state, pipeline.FrameInput(m.log_time, m.sequence, image, heading, depth), cfg, camera)
        took["in the fold"] = min(took["in the fold"], spent["decode"])
        spent.clear()
        try:
            lf.decode_grey = timed_decode  # type: ignore[assignment]
            engine.replay([log], out)
        finally:
            lf.decode_grey = decode  # type: ignore[assignment]
        took["in the replay"] = min(took["in the replay"], spent["decode"])
    return took.pop("engine"), took, len(results)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the benchmark dives")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    bench = _bench_replay()
    with tempfile.TemporaryDirectory() as d:
        dd = Path(d)
        for label, follow in (("vehicle still, the fish wanders off and back", False),
                              ("vehicle following the fish (fish in view)", True)):  # fmt: skip
            log = dd / f"dive-{follow}.mcap"
            bench.make_log(log, args.seconds, seed=1, follow=follow)
            plain, timed, frames, acc = breakdown(log, dd / "out.mcap")
            n = max(frames, 1)
            print(f"== {args.seconds:g} s dive, {label}: {frames} frames ==")
            print(f"replay {1e3 * plain / n:.3f} ms/frame ({args.seconds / plain:.1f}x real time); with the timers "
                  f"{1e3 * timed / n:.3f} (their own cost {1e3 * (timed - plain) / n:.3f})")  # fmt: skip
            covered = sum(acc[name] for name, _, _, depth in PARTS if depth == 0)
            for i, (name, _, _, depth) in enumerate(PARTS):
                _line(name, depth, acc[name], n, timed)
                kids = [acc[k] for k, _, _, _ in _children(i)]
                if kids:
                    _line("its own work beyond the parts below", depth + 1, acc[name] - sum(kids), n, timed)
            _line("reading, ordering, the loop (no timer)", 0, timed - covered, n, timed)
            alone, decode, m = engine_alone(log, dd / "out.mcap", bench._frame_steps(log))
            print(f"the engine alone (each frame's pipeline result from memory, no decode; the same output bytes): "
                  f"{1e3 * alone / m:.3f} ms/frame")  # fmt: skip
            print("the JPEG decode " + ", ".join(f"{where} {1e3 * t / m:.3f}" for where, t in decode.items())
                  + " ms/frame (best of 5 each, interleaved)")  # fmt: skip
            print()


def _children(i: int) -> list[tuple[str, Any, str, int]]:
    """The parts directly inside part ``i`` (the next deeper ones, up to the next part at its depth)."""
    depth, out = PARTS[i][3], []
    for part in PARTS[i + 1 :]:
        if part[3] <= depth:
            break
        if part[3] == depth + 1:
            out.append(part)
    return out


def _line(name: str, depth: int, seconds: float, frames: int, total: float) -> None:
    print(f"{'  ' * depth}{name:<{54 - 2 * depth}s} {1e3 * seconds / frames:7.3f} ms/frame  {100 * seconds / total:5.1f} %")

if __name__ == "__main__":
    main()
