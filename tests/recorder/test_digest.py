"""FileDigest: a file's SHA-256 from the bytes a reader reads, whatever its seeks, each byte hashed once."""

from __future__ import annotations

import hashlib
import io
import tempfile
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from recorder.digest import FileDigest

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
