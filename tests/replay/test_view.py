"""``rovlog view``: the .rrd it writes is checked with Rerun's own command-line tool."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ROVLOG = [sys.executable, "-m", "rovlog.cli"]
RERUN = str(Path(sys.executable).with_name("rerun"))
ENV = {**os.environ, "RERUN_TELEMETRY_ENABLED": "false"}


def rrd_entities(rrd: Path) -> dict[str, str]:
    """Entity path → the component columns Rerun's ``rrd print`` lists for it."""
    verify = subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60, env=ENV)
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run([RERUN, "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120, env=ENV)
    assert printed.returncode == 0, printed.stderr
    out: dict[str, str] = {}
    for line in printed.stdout.splitlines():
        if line.startswith("Chunk(") and " - /" in line:
            path, _, cols = line.split(" - ", 1)[1].partition(" - ")
            out[path.strip()] = out.get(path.strip(), "") + cols
    return out


def view(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ROVLOG, "view", *args], capture_output=True, text=True, timeout=120, env=ENV)


def test_view_of_a_recorded_log(tmp_path: Path) -> None:
    rrd = tmp_path / "sample.rrd"
    r = view(str(REPO / "logs" / "sample-pro4.mcap"), "--save", str(rrd))
    assert r.returncode == 0, r.stderr
    assert "open it with: rerun" in r.stdout
    ents = rrd_entities(rrd)
    assert "EncodedImage" in ents["/world/vehicle/camera/image"]
    assert "Pinhole" in ents["/world/vehicle/camera"]
    assert "Transform3D" in ents["/world/vehicle"]
    for path in ("/plots/vehicle/heading", "/plots/vehicle/depth", "/plots/range/truth", "/plots/bearing/truth",
                 "/plots/commands/run/port", "/plots/link/frames_ok", "/world/fish/truth", "/world/vehicle_path",
                 "/world/vehicle/camera/image/truth"):  # fmt: skip
        assert path in ents, path
    assert "Scalars" in ents["/plots/range/truth"]


def test_a_view_from_start_reads_the_log_from_there_and_keeps_its_calibration(tmp_path: Path) -> None:
    rrd = tmp_path / "late.rrd"
    r = view(str(REPO / "logs" / "sample-pro4.mcap"), "--start", "2", "--save", str(rrd))
    assert r.returncode == 0, r.stderr
    ents = rrd_entities(rrd)
    assert "Pinhole" in ents["/world/vehicle/camera"]  # (the calibration was sent once, at the start)
    assert "EncodedImage" in ents["/world/vehicle/camera/image"]
    everything = int(view(str(REPO / "logs" / "sample-pro4.mcap"), "--save", str(tmp_path / "all.rrd"))
                     .stdout.split("viewed ")[1].split(" messages")[0])  # fmt: skip
    assert 0 < int(r.stdout.split("viewed ")[1].split(" messages")[0]) < everything


def _raw_copy(src: Path, dst: Path) -> None:
    """``src`` with its camera frames as raw (uncompressed) images, the rest as it is."""
    from recorder import logformat as lf
    from recorder.writer import LogWriter, WriterConfig

    raw = lf.get_image_codec("raw")
    topics = {**lf.JSON_TOPICS, lf.TOPIC_IMAGE: raw.spec, lf.TOPIC_CALIBRATION: lf.CALIBRATION}
    w = LogWriter(dst, topics, metadata={"log_format_version": "1"}, monotonic_ns=lambda: 0,
                  config=WriterConfig(flush_interval_s=float("inf")))  # fmt: skip
    for m in lf.iter_log(src):
        data = raw.encode(lf.decode_image(m.schema_name, m.data), m.log_time) if m.topic == lf.TOPIC_IMAGE else m.data
        if m.topic in topics:
            w.write(m.topic, m.log_time, m.publish_time, m.sequence, data)
    w.close()


def test_a_long_dive_is_drawn_small_at_a_lower_frame_rate_and_raw_frames_as_jpeg(tmp_path: Path) -> None:
    sample = REPO / "logs" / "sample-pro4.mcap"  # 82 frames in 4.07 s
    r = view(str(sample), "--image-hz", "5", "--save", str(tmp_path / "5hz.rrd"))
    assert r.returncode == 0, r.stderr
    counts = re.search(r", (\d+) frames \((\d+) more left out by --image-hz\)", r.stdout)
    assert counts is not None, r.stdout
    shown, left_out = int(counts[1]), int(counts[2])
    assert shown == 21 and shown + left_out == 82  # the first frame of each 0.2 s of log time
    ents = rrd_entities(tmp_path / "5hz.rrd")
    assert "EncodedImage" in ents["/world/vehicle/camera/image"] and "Scalars" in ents["/plots/vehicle/heading"]
    raw = tmp_path / "raw.mcap"
    _raw_copy(sample, raw)
    for args, drawn in ((("--save", str(tmp_path / "raw.rrd")), "Image:buffer"),
                        (("--jpeg-quality", "80", "--save", str(tmp_path / "jpeg.rrd")), "EncodedImage")):  # fmt: skip
        r = view(str(raw), *args)
        assert r.returncode == 0 and "82 frames" in r.stdout, r.stderr
        assert drawn in rrd_entities(Path(args[-1]))["/world/vehicle/camera/image"]
    assert (tmp_path / "jpeg.rrd").stat().st_size * 5 < (tmp_path / "raw.rrd").stat().st_size
    for bad in (("--image-hz", "0"), ("--jpeg-quality", "101")):
        r = view(str(raw), *bad, "--save", str(tmp_path / "x.rrd"))
        assert r.returncode == 2 and r.stderr.startswith(f"rovlog: {bad[0]} ") and "Traceback" not in r.stderr


def test_view_bad_input(tmp_path: Path) -> None:
    r = view(str(tmp_path / "missing.mcap"), "--save", str(tmp_path / "x.rrd"))
    assert r.returncode == 2 and "no such file" in r.stderr
    r = view(str(REPO / "logs" / "sample-pro4.mcap"))
    assert r.returncode == 2 and "--save" in r.stderr


def test_the_default_blueprint_is_in_the_file(tmp_path: Path) -> None:
    rrd = tmp_path / "bp.rrd"
    assert view(str(REPO / "logs" / "sample-pro4.mcap"), "--save", str(rrd)).returncode == 0
    printed = subprocess.run([RERUN, "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=60, env=ENV)
    text = printed.stdout
    assert "Blueprint," in text
    for name in ("camera", "3D", "range (m)", "bearing (deg)", "thrusters"):
        assert name in text or "ViewBlueprint:display_name" in text
    assert text.count("ViewBlueprint:class_identifier") >= 8  # camera, 3D, four plots, three small plots


def test_the_tracks_story_is_logged_as_events(tmp_path: Path) -> None:
    """A ``rovlog run`` dive's /track/state: each time the track is confirmed or dropped is a TextLog
    entry (with replacements), beside the link's events."""
    rrd = tmp_path / "dive.rrd"
    r = view(str(REPO / "tests" / "golden" / "dive-seed21.mcap"), "--save", str(rrd))
    assert r.returncode == 0, r.stderr
    ents = rrd_entities(rrd)
    assert "TextLog" in ents["/log/track"]


def test_the_search_window_is_drawn_on_the_image(tmp_path: Path) -> None:
    """A replay of a dive (with its inputs) shows the tracking window each frame was searched in."""
    out = tmp_path / "replayed.mcap"
    r = subprocess.run([*ROVLOG, "replay", str(REPO / "tests" / "golden" / "dive-seed21.mcap"), "--out", str(out),
                        "--with-inputs", "--quiet"], capture_output=True, text=True, timeout=120, env=ENV)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rrd = tmp_path / "replayed.rrd"
    assert view(str(out), "--save", str(rrd)).returncode == 0
    ents = rrd_entities(rrd)
    assert "Boxes2D:half_sizes" in ents["/world/vehicle/camera/image/window"]


def _our_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("rovlog")]  # (not the viewer's own log lines)


def test_no_viewer_to_spawn_is_one_line_not_a_traceback(tmp_path: Path) -> None:
    # this Python under another name, in a folder without a rerun beside it, and no rerun on PATH
    import site

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "python").symlink_to(sys.executable)
    env = {**ENV, "PATH": "/usr/bin:/bin", "PYTHONPATH": os.pathsep.join([str(REPO), *site.getsitepackages()])}
    r = subprocess.run([str(bin_dir / "python"), "-m", "rovlog.cli", "view", str(REPO / "logs" / "sample-pro4.mcap"),
                        "--spawn"], capture_output=True, text=True, timeout=120, env=env)  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert _our_lines(r.stderr) == [
        "rovlog: cannot spawn a Rerun viewer: Failed to find Rerun Viewer executable in PATH (save the recording "
        "to a file instead, or give a running viewer's URL)"
    ]


def test_a_viewer_that_never_answers_is_one_line_not_a_traceback(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = view(str(REPO / "logs" / "sample-pro4.mcap"), "--connect", f"rerun+http://127.0.0.1:{port}/proxy")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    ours = _our_lines(r.stderr)
    assert len(ours) == 1 and ours[0].startswith("rovlog: the Rerun viewer could not be reached: ") and str(port) in ours[0]
