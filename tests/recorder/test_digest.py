"""FileDigest: a file's SHA-256 from the bytes a reader reads, whatever its seeks, each byte hashed once."""

from __future__ import annotations

import hashlib
import io
import logging
import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from recorder.digest import FileDigest, HashCache, WrittenDigest

# a reader's moves: ("read", n) reads n bytes (-1: to the end); ("seek", offset, whence)
moves = st.lists(
    st.one_of(
        st.tuples(st.just("read"), st.integers(-1, 3000)),
        st.tuples(st.just("seek"), st.integers(0, 5000), st.just(io.SEEK_SET)),
        st.tuples(st.just("seek"), st.integers(-300, 300), st.just(io.SEEK_CUR)),
        st.tuples(st.just("seek"), st.integers(-5000, 0), st.just(io.SEEK_END)),
    ),
    max_size=30,
)


@settings(max_examples=150, deadline=None)
@given(data=st.binary(max_size=4000), moves=moves, finish_open=st.booleans())
def test_any_reads_and_seeks_give_the_files_sha256_and_the_bytes_read(
    data: bytes, moves: list[tuple], finish_open: bool
) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "f.bin"
        path.write_bytes(data)
        digest = FileDigest(path)
        with open(path, "rb") as raw:
            f = digest.reading(raw)
            for move in moves:
                if move[0] == "read":
                    pos = f.tell()
                    got = f.read(move[1])
                    want = data[pos:] if move[1] < 0 else data[pos : pos + move[1]]
                    assert got == want  # the reader's bytes are the file's: the hashing moved nothing
                    assert f.tell() == raw.tell() == pos + len(got)
                else:
                    try:
                        f.seek(move[1], move[2])
                    except OSError:  # (before the start of the file: as the file itself refuses it)
                        pass
                    assert f.tell() == raw.tell()
            assert digest.hashed_bytes <= len(data)
            if finish_open:
                digest.finish(raw)
        assert digest.hexdigest() == hashlib.sha256(data).hexdigest()
        assert digest.hexdigest() == hashlib.sha256(data).hexdigest()  # (again: the same)


def test_a_reader_read_through_hashes_the_whole_file_as_it_goes(tmp_path: Path) -> None:
    data = bytes(range(256)) * 5000
    path = tmp_path / "f.bin"
    path.write_bytes(data)
    digest = FileDigest(path)
    with open(path, "rb") as raw:
        f = digest.reading(raw)
        f.read(100)
        f.seek(1000, io.SEEK_CUR)  # skipped unread: hashed when the reader reads past it
        f.read(10)
        assert digest.hashed_bytes == 1110
        while f.read(1 << 16):
            pass
        assert digest.hashed_bytes == len(data)
        digest.finish(raw)  # (the reader is done: nothing is left to read)
    path.unlink()  # (finished: the digest needs the file no more)
    assert digest.hexdigest() == hashlib.sha256(data).hexdigest()


def test_a_file_never_read_is_hashed_whole(tmp_path: Path) -> None:
    path = tmp_path / "f.bin"
    path.write_bytes(b"x" * (3 << 20))
    assert FileDigest(path).hexdigest() == hashlib.sha256(b"x" * (3 << 20)).hexdigest()


def _read_through(digest: FileDigest, path: Path) -> None:
    with open(path, "rb") as raw:
        f = digest.reading(raw)
        while f.read(1 << 16):
            pass
        digest.finish(raw)


def test_a_cached_sha256_is_given_without_hashing_and_only_for_the_file_as_it_was(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    cache = HashCache(tmp_path / "cache")
    path = tmp_path / "f.bin"
    data = bytes(range(256)) * 4000
    path.write_bytes(data)
    first = FileDigest(path, cache)
    _read_through(first, path)
    assert not first.cached and first.hexdigest() == hashlib.sha256(data).hexdigest()
    assert len(list((tmp_path / "cache").iterdir())) == 1  # kept
    again = FileDigest(path, cache)
    assert again.cached
    _read_through(again, path)
    assert again.hashed_bytes == 0 and again.hexdigest() == hashlib.sha256(data).hexdigest()  # nothing hashed
    # rewritten in place, same size, its modification time put back: its change time moved, so not the entry
    st = os.stat(path)
    changed = data[:-1] + b"!"
    path.write_bytes(changed)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert os.stat(path).st_mtime_ns == st.st_mtime_ns and os.stat(path).st_size == st.st_size
    rewritten = FileDigest(path, cache)
    assert not rewritten.cached and rewritten.hexdigest() == hashlib.sha256(changed).hexdigest()
    # changed after a cached digest began (read while it changes): hashed again at the end, and said
    during = FileDigest(path, cache)
    assert during.cached
    path.write_bytes(data)
    with caplog.at_level(logging.WARNING, logger="recorder.digest"):
        assert during.hexdigest() == hashlib.sha256(data).hexdigest() and not during.cached
    assert "changed while it was read" in caplog.text


def test_a_file_growing_while_it_is_hashed_is_not_kept(tmp_path: Path) -> None:
    # (a log still being recorded)
    cache = HashCache(tmp_path / "cache")
    path = tmp_path / "growing.mcap"
    path.write_bytes(b"a" * 10_000)
    digest = FileDigest(path, cache)
    with open(path, "ab") as w:
        w.write(b"b" * 10_000)
    assert digest.hexdigest() == hashlib.sha256(b"a" * 10_000 + b"b" * 10_000).hexdigest()
    assert not (tmp_path / "cache").exists() and not FileDigest(path, cache).cached


def test_a_damaged_or_unwritable_cache_is_said_and_the_hash_taken_all_the_same(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "f.bin"
    path.write_bytes(b"x" * 5000)
    want = hashlib.sha256(b"x" * 5000).hexdigest()
    cache = HashCache(tmp_path / "cache")
    FileDigest(path, cache).hexdigest()
    (entry,) = (tmp_path / "cache").iterdir()
    for garbage in (b"not a hash\n", b"\xff\xfe" * 40, b"", want.upper().encode()):
        entry.write_bytes(garbage)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="recorder.digest"):
            d = FileDigest(path, cache)
            assert not d.cached and d.hexdigest() == want
        assert str(entry) in caplog.text and "hashed again" in caplog.text
        assert entry.read_text() == want + "\n"  # (and put right)
    blocked = tmp_path / "blocked"
    blocked.write_text("a file where the cache directory would be")
    unwritable = HashCache(blocked / "cache")
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="recorder.digest"):
        assert FileDigest(path, unwritable).hexdigest() == want
        assert FileDigest(path, unwritable).hexdigest() == want
    assert caplog.text.count("cannot be written") == 1  # said once
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="recorder.digest"):  # the cache's own path a file
        assert FileDigest(path, HashCache(blocked)).hexdigest() == want
    assert f"hash cache {blocked}: cannot be written (not a directory): hashes not kept" in caplog.text


def test_a_file_is_hashed_as_it_is_written_and_kept_once_closed_whole(tmp_path: Path) -> None:
    cache = HashCache(tmp_path / "cache")
    path = tmp_path / "w.bin"
    data = os.urandom(50_000)
    digest = WrittenDigest(path)
    with open(path, "wb") as raw:
        f = digest.writing(raw)
        for i in range(0, len(data), 7000):  # (bytes and a memoryview: what a writer hands a file)
            f.write(data[i : i + 3500])
            f.write(memoryview(data)[i + 3500 : i + 7000])
        assert f.tell() == len(data) == digest.written
        f.flush()
    state = digest.keep(cache)
    assert state is not None and state.size == len(data)
    read = FileDigest(path, cache)
    assert read.cached and read.hexdigest() == hashlib.sha256(data).hexdigest()  # known, not read
    assert read.hashed_bytes == 0
    cache.forget(state)  # (the file removed: its entry with it)
    assert not list(cache.directory.iterdir()) and not FileDigest(path, cache).cached


def test_a_written_file_is_not_kept_if_a_write_failed_or_it_changed_after(tmp_path: Path) -> None:
    cache = HashCache(tmp_path / "cache")
    path = tmp_path / "w.bin"
    digest = WrittenDigest(path)
    with open(path, "wb") as raw:
        digest.writing(raw).write(b"x" * 1000)
    with open(path, "ab") as other:  # written to after the writer closed it: not the bytes it wrote
        other.write(b"y")
    assert digest.keep(cache) is None and not cache.directory.exists()
    # a full disk (Linux's /dev/full: every write of the buffer fails with ENOSPC)
    full = WrittenDigest(Path("/dev/full"))
    with pytest.raises(OSError), open("/dev/full", "wb") as raw:
        f = full.writing(raw)
        f.write(b"x" * 100)  # (buffered)
        f.flush()  # (fails)
    assert full.broken and full.keep(cache) is None and not cache.directory.exists()
