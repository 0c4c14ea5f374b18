"""Recorder benchmark: sustained capture, CPU share, and write throughput against a bare mcap writer.

Prints figures; asserts nothing. Run with ``make bench`` or ``.venv/bin/python bench/record.py [--seconds 60]``.

1. Write throughput: ``LogWriter`` versus a bare ``mcap.writer.Writer`` writing the same 640×480 BGR
   frames and telemetry in the same process, interleaved runs, median of each (ratio target ≥ 0.9).
2. Sustained recording: the full ``Recorder`` (link to the simulator over a real pty at 100 Hz, camera
   frames at 30 Hz 640×480 BGR) for ``--seconds``; dropped frames (target 0) and the process's CPU use as
   a share of one core (target ≤ 15 % with zstd).
3. The largest 1920×1080 BGR frame rate sustained without drops.
4. A dive left by a crash (cut, or zeros from the cut on): the frames read against those on the disk whole.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hwlink.camera_model import NOMINAL_PRO_CAMERA  # noqa: E402
from hwlink.clock import MonotonicClock  # noqa: E402
from hwlink.messages import STOP  # noqa: E402
from recorder import logformat as lf  # noqa: E402
from recorder.digest import HashCache  # noqa: E402
from recorder.record import RecordConfig, Recorder  # noqa: E402
from recorder.writer import LogWriter, WriterConfig  # noqa: E402


def scene_frames(n: int, size: tuple[int, int]) -> list[np.ndarray]:
    """Frames from the simulator's renderer (realistic compressibility), resized to ``size`` (w, h)."""
    from hwlink.sim.render import Renderer
    from hwlink.sim.world import World, WorldConfig

    world = World(WorldConfig(seed=11))
    renderer = Renderer(NOMINAL_PRO_CAMERA, seed=11)
    frames = []
    for _ in range(n):
        world.step(1 / 30, STOP)
        img = renderer.render(world)
        if (img.shape[1], img.shape[0]) != size:
            img = cv2.resize(img, size, interpolation=cv2.INTER_LINEAR)
        frames.append(img)
    return frames


def bare_write(path: Path, images: list[bytes], telemetry: list[bytes]) -> float:
    t0 = time.perf_counter()
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema(lf.RAW_IMAGE.schema_name, "protobuf", lf.RAW_IMAGE.schema_bytes())
        cid = w.register_channel(lf.TOPIC_IMAGE, "protobuf", sid)
        sid2 = w.register_schema(lf.COMPASS.schema_name, "jsonschema", lf.COMPASS.schema_bytes())
        cid2 = w.register_channel(lf.TOPIC_COMPASS, "json", sid2)
        k = 0
        for i, img in enumerate(images):
            w.add_message(cid, i, img, i, i)
            for _ in range(3):
                w.add_message(cid2, i, telemetry[k % len(telemetry)], i, k)
                k += 1
        w.finish()
    return time.perf_counter() - t0


def ours_write(path: Path, images: list[bytes], telemetry: list[bytes], level: int = 1,
               hash_cache: HashCache | None = None, sync: bool = False) -> float:  # fmt: skip
    t0 = time.perf_counter()
    topics = {lf.TOPIC_IMAGE: lf.RAW_IMAGE, lf.TOPIC_COMPASS: lf.COMPASS}
    w = LogWriter(path, topics, metadata={"bench": "1"}, monotonic_ns=time.monotonic_ns,
                  config=WriterConfig(zstd_level=level, sync=sync), hash_cache=hash_cache)  # fmt: skip
    k = 0
    for i, img in enumerate(images):
        w.write(lf.TOPIC_IMAGE, i, i, i, img)
        for _ in range(3):
            w.write(lf.TOPIC_COMPASS, i, i, k, telemetry[k % len(telemetry)])
            k += 1
    w.close()
    return time.perf_counter() - t0


def throughput(frames: list[np.ndarray]) -> None:
    codec = lf.get_image_codec("raw")
    images = [codec.encode(frames[i % len(frames)], i) for i in range(300)]
    telemetry = [lf.COMPASS.encode({"heading_deg": float(i), "pitch_deg": 0.0, "roll_deg": 0.0}) for i in range(100)]
    total_mb = sum(map(len, images)) / 1e6
    with tempfile.TemporaryDirectory() as d:
        bare, ours, ours3, hashed, synced = [], [], [], [], []
        for _ in range(5):
            bare.append(bare_write(Path(d) / "bare.mcap", images, telemetry))
            ours.append(ours_write(Path(d) / "ours.mcap", images, telemetry))
            ours3.append(ours_write(Path(d) / "ours3.mcap", images, telemetry, level=3))
            hashed.append(ours_write(Path(d) / "hashed.mcap", images, telemetry, hash_cache=HashCache(Path(d) / "h")))
            synced.append(ours_write(Path(d) / "synced.mcap", images, telemetry, sync=True))
            sizes = {n: os.path.getsize(Path(d) / n) for n in ("bare.mcap", "ours.mcap", "ours3.mcap")}
    b, o, o3, oh, osy = (statistics.median(x) for x in (bare, ours, ours3, hashed, synced))
    print("== write throughput, 300 frames 640x480 BGR + 900 telemetry, median of 5 ==")
    print(f"bare mcap Writer (zstd 3)     : {total_mb / b:8.1f} MB/s  file {sizes['bare.mcap'] / 1e6:6.1f} MB")
    print(f"rovlog LogWriter (zstd 1, default): {total_mb / o:8.1f} MB/s  file {sizes['ours.mcap'] / 1e6:6.1f} MB")
    print(f"rovlog LogWriter (zstd 3)     : {total_mb / o3:8.1f} MB/s  file {sizes['ours3.mcap'] / 1e6:6.1f} MB")
    print(f"ratio ours/bare, same level 3 : {b / o3:8.3f}   (target >= 0.9)")
    print(f"ratio ours default/bare       : {b / o:8.3f}")
    print(f"rovlog LogWriter (zstd 1), each file's SHA-256 taken as written (rovlog record's default): "
          f"{total_mb / oh:8.1f} MB/s, {oh / o:.3f}x the time")  # fmt: skip
    print(f"rovlog LogWriter (zstd 1), each chunk closed on the timer and the file put on the disk (fdatasync "
          f"in a thread of its own; rovlog record's default): {total_mb / osy:8.1f} MB/s, {osy / o:.3f}x the time")  # fmt: skip


class FakeCapture:
    """A camera delivering pre-rendered frames at a fixed rate, behind cv2.VideoCapture's interface."""

    def __init__(self, frames: list[np.ndarray], fps: float) -> None:
        self._frames = frames
        self._period = 1.0 / fps
        self._next = time.monotonic()
        self._i = 0
        self.fps = fps

    def isOpened(self) -> bool:
        return True

    def read(self) -> tuple[bool, np.ndarray]:
        self._next += self._period
        delay = self._next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        img = self._frames[self._i % len(self._frames)]
        self._i += 1
        return True, img

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_FPS:
            return self.fps
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return float(self._frames[0].shape[1])
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(self._frames[0].shape[0])
        return 0.0

    def release(self) -> None:
        pass


def start_sim() -> tuple[subprocess.Popen[str], dict[str, str]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "rovlog.cli", "sim", "--seed", "5"], stdout=subprocess.PIPE, text=True, cwd=ROOT
    )
    assert proc.stdout is not None
    return proc, json.loads(proc.stdout.readline())


def sustained(frames: list[np.ndarray], fps: float, seconds: float, link: str, link_hz: float,
              hashed: bool = True) -> dict[str, float]:  # fmt: skip
    """A recording of ``frames`` from a capture at ``fps``; ``hashed``: each file's SHA-256 taken as it is
    written and kept in a hash cache, as ``rovlog record`` does by default."""
    with tempfile.TemporaryDirectory() as d:
        cfg = RecordConfig(
            link=link, camera="0", out=Path(d) / "s.mcap", duration_s=seconds, link_rate_hz=link_hz,
            image_codec="raw", compression="zstd", hash_cache=Path(d) / "hashes" if hashed else None,
        )  # fmt: skip
        rec = Recorder(cfg, MonotonicClock(), open_capture=lambda src: FakeCapture(frames, fps))
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        t0 = time.monotonic()
        result = rec.run()
        wall = time.monotonic() - t0
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        size = sum(os.path.getsize(p) for p in result.paths)
    return {
        "frames": result.frames,
        "dropped": result.frames_dropped,
        "telemetry_hz": result.telemetry / wall,
        "cpu_share": cpu / wall,
        "mb_per_s": size / 1e6 / wall,
        "fps": result.frames / wall,
    }


def cut_dives(seconds: float = 60.0, cuts: int = 20) -> None:
    """A dive as ``rovlog record`` writes it (JPEG-sized frames at 20 Hz, telemetry, chunks closed each
    second), then left as a crash leaves it: cut at seeded random points (a kill, or a power cut on a file
    system that keeps what reached the disk), or with zeros from there to its full length (one that had made
    the file longer first). What is read of it against the frames whose bytes are on the disk whole."""
    import random

    rng = random.Random(7)
    frames = [rng.randbytes(25_000) for _ in range(40)]  # (a 640x480 JPEG's size; random: stored uncompressed)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "dive.mcap"
        clock = [0]
        topics = {lf.TOPIC_IMAGE: lf.COMPRESSED_IMAGE, lf.TOPIC_COMPASS: lf.COMPASS, lf.TOPIC_DEPTH: lf.DEPTH}
        w = LogWriter(path, topics, metadata={"bench": "1"}, monotonic_ns=lambda: clock[0])
        for i in range(round(seconds * 20)):
            clock[0] = t = i * 50_000_000
            w.write(lf.TOPIC_IMAGE, t, t, i, frames[i % len(frames)])
            w.write(lf.TOPIC_COMPASS, t + 1, t + 1, i, lf.COMPASS.encode({"heading_deg": float(i % 360)}))
            w.write(lf.TOPIC_DEPTH, t + 2, t + 2, i, lf.DEPTH.encode({"depth_m": 1.0}))
        w.close()
        data = path.read_bytes()
        ends, at = [], 0  # each frame's last byte in the file
        for m in lf.iter_log(path, topics={lf.TOPIC_IMAGE}):
            at = data.index(m.data, at)
            ends.append(at + len(m.data))
        crashed = Path(d) / "crashed.mcap"
        print(f"\n== a {seconds:g} s dive ({len(data) / 2**20:.1f} MiB) left by a crash, {cuts} seeded points each ==")
        for how in ("cut there (a kill; a power cut)", "zeros from there on (a file system that grew the file first)"):
            whole = read = salvaged = 0
            took = 0.0
            for _ in range(cuts):
                stop = rng.randrange(len(data) // 10, len(data))
                crashed.write_bytes(data[:stop] if how.startswith("cut") else data[:stop] + bytes(len(data) - stop))
                report = lf.ReadReport(str(crashed))
                t0 = time.perf_counter()
                read += sum(1 for _ in lf.iter_log(crashed, topics={lf.TOPIC_IMAGE}, report=report))
                took += time.perf_counter() - t0
                whole += sum(1 for e in ends if e <= stop)
                salvaged += report.salvaged_messages
            print(f"{how}: frames whole on the disk {whole / cuts:.1f}, read {read / cuts:.1f} a crash "
                  f"(lost: {(whole - read) / cuts:.1f}); messages taken from the chunk being written "
                  f"{salvaged / cuts:.1f}; read in {1e3 * took / cuts:.0f} ms")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0, help="sustained 640x480 run length")
    ap.add_argument("--hd-seconds", type=float, default=8.0, help="length of each 1920x1080 trial")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    frames = scene_frames(30, (640, 480))
    throughput(frames)
    cut_dives()

    proc, ends = start_sim()
    try:
        print(f"\n== sustained: 640x480 BGR at 30 Hz + link at 100 Hz for {args.seconds:g} s (zstd, raw frames) ==")
        s = sustained(frames, 30.0, args.seconds, ends["link"], 100.0)
        print(
            f"frames {s['frames']:.0f} ({s['fps']:.2f} Hz), dropped {s['dropped']:.0f} (target 0); "
            f"telemetry {s['telemetry_hz']:.1f} Hz; written {s['mb_per_s']:.1f} MB/s"
        )
        print(f"recorder CPU: {100 * s['cpu_share']:.1f} % of one core (target <= 15 %)")
        bare = sustained(frames, 30.0, args.seconds, ends["link"], 100.0, hashed=False)
        print(f"  the same with --no-hash-cache (no SHA-256 taken as the file is written): "
              f"{100 * bare['cpu_share']:.1f} % of one core, dropped {bare['dropped']:.0f}")  # fmt: skip

        print(f"\n== 1920x1080 BGR: largest rate without drops ({args.hd_seconds:g} s per trial) ==")
        hd = scene_frames(10, (1920, 1080))
        best = 0.0
        for fps in (5, 10, 15, 20, 25, 30, 40, 60):
            r = sustained(hd, float(fps), args.hd_seconds, ends["link"], 20.0)
            ok = r["dropped"] == 0 and r["fps"] >= 0.97 * fps
            print(f"  {fps:3d} Hz: got {r['fps']:6.2f} Hz, dropped {r['dropped']:4.0f}, CPU {100 * r['cpu_share']:5.1f} %"
                  f" {'ok' if ok else 'FAIL'}")  # fmt: skip
            if not ok:
                break
            best = float(fps)
        print(f"largest sustained 1920x1080 rate: {best:g} Hz")
    finally:
        proc.terminate()
        proc.wait(10)


if __name__ == "__main__":
    main()
