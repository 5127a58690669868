"""The node's state on disk (irld_ros.node.persistence), on real files: the locked state
directory, recovery of a damaged transition log, a full disk (a real small tmpfs),
symbolic links, set-aside names, and a seeded fuzz over logs."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import random
import subprocess
import sys
import tracemalloc
from dataclasses import replace
from pathlib import Path

import pytest

from irld_ros.core.errors import StateDirError
from irld_ros.core.maps.load import load_map
from irld_ros.core.maps.thesis import designed_map
from irld_ros.node import persistence as P
from irld_ros.node.buffers import TransitionRecord
from irld_ros.node.persistence import (
    HEADER_SIZE,
    MAGIC,
    RECORD_SIZE,
    SNAPSHOT_VERSION,
    StateDir,
    TransitionLog,
    atomic_write,
    decode_records,
    default_state_dir,
    encode_record,
    read_snapshot,
    scan_records,
    write_map,
    write_snapshot,
)
from irld_ros.node.persistence import files as persistence_files
from irld_ros.node.persistence import records as persistence_records
from irld_ros.node.persistence.log import parked_path

FP = bytes(range(32))
OTHER_FP = bytes([7]) * 32


def _record(i: int) -> TransitionRecord:
    return TransitionRecord(seq=i, s=i % 49, a=i % 5, s_next=(i + 1) % 49, episode=i // 15, stamp_ns=1_000_000_000 + i)


def _records(n: int, first: int = 0) -> list[TransitionRecord]:
    return [_record(i) for i in range(first, first + n)]


def _write_log(directory: Path, records: list[TransitionRecord], fingerprint: bytes = FP) -> bytes:
    """A real log written by TransitionLog; returns its bytes."""
    log = TransitionLog(directory, fingerprint)
    log.open()
    log.append(records)
    log.close()
    return (directory / P.LOG_NAME).read_bytes()


def _offset(i: int) -> int:
    """Where record i starts in a log."""
    return HEADER_SIZE + i * RECORD_SIZE


def _one_sentence(message: str) -> None:
    assert "\n" not in message and "Traceback" not in message and message.strip()


# ------------------------------------------------------------------- state directory


def test_default_state_dir_follows_the_fully_qualified_node_name(monkeypatch, tmp_path):
    monkeypatch.setenv("ROS_HOME", str(tmp_path))
    assert default_state_dir("/person1/estimator") == tmp_path / "irld_ros" / "person1" / "estimator"
    assert default_state_dir("/person2/estimator") == tmp_path / "irld_ros" / "person2" / "estimator"
    assert default_state_dir("/estimator") == tmp_path / "irld_ros" / "estimator"
    assert default_state_dir("/lab/a/estimator") == tmp_path / "irld_ros" / "lab" / "a" / "estimator"
    monkeypatch.delenv("ROS_HOME")
    assert default_state_dir("/estimator") == Path.home() / ".ros" / "irld_ros" / "estimator"
    assert StateDir.of_node("/person1/estimator", str(tmp_path / "mine")).path == tmp_path / "mine"


def test_state_dir_is_created_with_mode_0700(tmp_path):
    with StateDir(tmp_path / "ros" / "irld_ros" / "person1" / "estimator") as state:
        assert state.locked
        assert (os.stat(state.path).st_mode & 0o777) == 0o700
        assert (state.path / P.LOCK_NAME).is_file()


def test_a_second_node_on_a_locked_state_dir_is_refused(tmp_path):
    first = StateDir(tmp_path / "state", owner="/person1/estimator").acquire()
    with pytest.raises(StateDirError, match=r"is in use by another estimator node \(/person1/estimator pid \d+\)") as info:
        StateDir(tmp_path / "state", owner="/person2/estimator").acquire()
    _one_sentence(str(info.value))
    first.release()
    with StateDir(tmp_path / "state", owner="/person2/estimator") as second:
        assert second.locked


def test_the_lock_holds_across_processes(tmp_path):
    held = StateDir(tmp_path / "state", owner="/held").acquire()
    code = (
        "import sys\nfrom irld_ros.node.persistence import StateDir\n"
        "try:\n    StateDir(sys.argv[1]).acquire()\nexcept ValueError as e:\n    print(e); sys.exit(2)\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "state")], capture_output=True, text=True, timeout=60, check=False)
    assert out.returncode == 2 and "in use by another estimator node (/held pid" in out.stdout, out.stderr
    held.release()


@contextlib.contextmanager
def _tmpfs(directory: Path, *options: str):
    """A real tmpfs mounted at ``directory`` (root only), unmounted afterwards."""
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    directory.mkdir(parents=True, exist_ok=True)
    mount = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", ",".join(options), "tmpfs", str(directory)], capture_output=True, text=True, check=False
    )
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mount.stderr.strip()}")
    try:
        yield directory
    finally:
        subprocess.run(["umount", "-l", str(directory)], check=False)


def _refusals(tmp_path: Path):
    """(what, path, pattern) of state directories that must be refused."""
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    (tmp_path / "a_file").write_text("x")
    yield "a symbolic link", tmp_path / "link", r"is a symbolic link; give the real directory"
    yield "a file", tmp_path / "a_file", r"'.*a_file' is a file, not a directory"
    yield "under a file", tmp_path / "a_file" / "sub" / "state", r"is under '.*a_file', which is a file"


def test_state_dir_that_is_no_real_directory_is_refused_with_one_sentence(tmp_path):
    for _what, path, pattern in _refusals(tmp_path):
        with pytest.raises(StateDirError, match=pattern) as info:
            StateDir(path).acquire()
        _one_sentence(str(info.value))
    assert (tmp_path / "a_file").read_text() == "x"
    assert list((tmp_path / "real").iterdir()) == []  # nothing was created through the link


def test_read_only_state_dir_is_refused(tmp_path):
    if os.geteuid() == 0:
        with _tmpfs(tmp_path / "ro", "ro", "size=16k") as ro:
            for path in (ro, ro / "state"):
                with pytest.raises(StateDirError, match="read-only file system") as info:
                    StateDir(path).acquire()
                _one_sentence(str(info.value))
    else:
        (tmp_path / "ro").mkdir(mode=0o500)
        with pytest.raises(StateDirError, match="not writable|permission denied"):
            StateDir(tmp_path / "ro").acquire()
        with pytest.raises(StateDirError, match="cannot be created: permission denied"):
            StateDir(tmp_path / "ro" / "state").acquire()


def test_state_dir_of_another_user_is_refused(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("giving a directory to another user needs root")
    (tmp_path / "theirs").mkdir()
    os.chown(tmp_path / "theirs", 12345, 12345)
    with pytest.raises(StateDirError, match=r"is owned by uid 12345, not by this user \(uid 0\)"):
        StateDir(tmp_path / "theirs").acquire()


def test_a_symlinked_lock_file_is_refused(tmp_path):
    (tmp_path / "state").mkdir(mode=0o700)
    (tmp_path / "state" / P.LOCK_NAME).symlink_to(tmp_path / "outside")
    with pytest.raises(StateDirError, match="lock file .* is a symbolic link"):
        StateDir(tmp_path / "state").acquire()
    assert not (tmp_path / "outside").exists()


def test_stale_temporaries_are_removed_when_the_state_dir_is_opened(tmp_path):
    state = tmp_path / "state"
    state.mkdir(mode=0o700)
    (state / "estimate.json.tmp").write_bytes(b"{ half a snapshot")  # SIGKILL during a save
    (state / "transitions.log.tmp").symlink_to(tmp_path / "outside")
    (state / "map.yaml.tmp").write_text("tiles: [")
    (tmp_path / "outside").write_text("keep")
    with StateDir(state):
        assert sorted(p.name for p in state.iterdir()) == [P.LOCK_NAME]
    assert (tmp_path / "outside").read_text() == "keep"


# ------------------------------------------------------------------- damaged logs


def test_torn_last_record_is_cut(tmp_path):
    full = _write_log(tmp_path, _records(10))
    (tmp_path / P.LOG_NAME).write_bytes(full + encode_record(_record(10))[:-3])  # a write cut short
    log = TransitionLog(tmp_path, FP)
    assert log.open() == _records(10)
    assert log.torn_bytes == RECORD_SIZE - 3 and log.skipped_records == 0 and log.damaged_copy is None
    assert "torn last record" in log.notes[0]
    assert (tmp_path / P.LOG_NAME).read_bytes() == full
    log.append([_record(10)])
    log.close()
    assert decode_records((tmp_path / P.LOG_NAME).read_bytes())[0] == _records(11)


@pytest.mark.parametrize(
    ("where", "lost"),
    [
        (_offset(3377) + 8 + 2, [3377]),  # a payload byte
        (_offset(3377) + 1, [3377]),  # the length field
        (_offset(3377) + 5, [3377]),  # the checksum
        (_offset(0) + 20, [0]),  # the first record
        (_offset(6752) + 30, [6752]),  # the last record: whole-sized, so damage, not a torn tail
    ],
)
def test_one_flipped_byte_loses_one_record_and_keeps_the_damaged_file(tmp_path, where, lost):
    n = 6753
    original = _write_log(tmp_path, _records(n))
    damaged = bytearray(original)
    damaged[where] ^= 0x5A
    (tmp_path / P.LOG_NAME).write_bytes(damaged)
    log = TransitionLog(tmp_path, FP)
    expected = [r for r in _records(n) if r.seq not in lost]
    assert log.open() == expected
    assert (log.skipped_records, log.skipped_bytes, log.torn_bytes) == (1, RECORD_SIZE, 0)
    assert log.damaged_copy is not None and log.damaged_copy.read_bytes() == bytes(damaged)
    assert log.damaged_copy.name.startswith("transitions.log.damaged-")
    assert f"skipped 1 record(s) ({RECORD_SIZE} of {len(damaged)} bytes)" in log.notes[0]
    assert "torn" not in log.notes[0] and "another map" not in log.notes[0]
    log.append([_record(n)])
    log.close()
    rewritten = (tmp_path / P.LOG_NAME).read_bytes()
    assert decode_records(rewritten) == (expected + [_record(n)], len(rewritten))
    again = TransitionLog(tmp_path, FP)  # the repaired log opens clean
    assert again.open() == expected + [_record(n)]
    assert again.notes == [] and again.skipped_records == 0
    again.close()


@pytest.mark.parametrize(
    ("mutate", "lost", "skipped"),
    [
        (lambda b: b[: _offset(10)] + bytes(3 * RECORD_SIZE) + b[_offset(13) :], range(10, 13), 3),  # zeroed block
        (lambda b: b[: _offset(10) + 17] + b"junk" + b[_offset(10) + 17 :], [10], 1),  # bytes inserted
        (lambda b: b[: _offset(10) + 17] + b[_offset(10) + 40 :], [10], 1),  # bytes deleted
        (lambda b: b[: _offset(10) + 9] + b[_offset(30) :], range(10, 30), 20),  # a stretch cut out
        (lambda b: b[: _offset(50)] + b"junk" + b[_offset(50) :], [], 0),  # bytes between records: none lost
        (lambda b: b + bytes(1000), [], -(-1000 // RECORD_SIZE)),  # a zero-filled tail after a power loss
    ],
)
def test_damage_in_the_middle_keeps_every_intact_record(tmp_path, mutate, lost, skipped):
    original = _write_log(tmp_path, _records(100))
    (tmp_path / P.LOG_NAME).write_bytes(mutate(original))
    log = TransitionLog(tmp_path, FP)
    assert log.open() == [r for r in _records(100) if r.seq not in lost]
    assert log.skipped_records == skipped and log.skipped_bytes > 0 and log.damaged_copy is not None
    log.close()


@pytest.mark.parametrize(
    ("content", "said"),
    [(b"", "is empty"), (b"NOTALOG!" + FP + encode_record(_record(0)), "has no valid header"), (MAGIC + FP[:5], "has no valid header")],
)
def test_empty_or_bad_magic_log_is_kept_aside_and_not_called_another_maps(tmp_path, content, said):
    (tmp_path / P.LOG_NAME).write_bytes(content)
    log = TransitionLog(tmp_path, FP)
    assert log.open() == []
    assert log.moved_aside is not None and log.moved_aside.read_bytes() == content
    assert log.moved_aside.name.startswith("transitions.log.damaged-")
    assert said in log.notes[0] and "another map" not in log.notes[0]
    log.append([_record(0)])
    log.close()
    assert decode_records((tmp_path / P.LOG_NAME).read_bytes())[0] == [_record(0)]


def test_log_of_another_map_is_kept_under_that_maps_name_and_comes_back_with_it(tmp_path):
    old = _write_log(tmp_path, _records(5), OTHER_FP)
    log = TransitionLog(tmp_path, FP)
    assert log.open() == []
    parked = parked_path(tmp_path / P.LOG_NAME, OTHER_FP)
    assert log.moved_aside is None and parked.read_bytes() == old
    assert "was written for another map" in log.notes[0] and str(parked) in log.notes[0]
    log.append(_records(3, first=100))
    log.close()
    back = TransitionLog(tmp_path, OTHER_FP)
    assert back.open() == _records(5)  # the other map again: its transitions are back
    back.close()
    assert decode_records(parked_path(tmp_path / P.LOG_NAME, FP).read_bytes())[0] == _records(3, first=100)


def test_switching_maps_back_and_forth_loses_no_map_s_transitions(tmp_path):
    """Map A -> B -> A -> B -> A: each map's log comes back with all it had, nothing set aside."""
    counts = {FP: 0, OTHER_FP: 0}
    for i, fp in enumerate([FP, OTHER_FP, FP, OTHER_FP, FP]):
        log = TransitionLog(tmp_path, fp)
        assert len(log.open()) == counts[fp]
        log.append(_records(10 * (i + 1), first=1000 * i))
        counts[fp] += 10 * (i + 1)
        log.close()
    assert counts == {FP: 90, OTHER_FP: 60}
    assert len(decode_records((tmp_path / P.LOG_NAME).read_bytes())[0]) == 90
    assert len(decode_records(parked_path(tmp_path / P.LOG_NAME, OTHER_FP).read_bytes())[0]) == 60
    assert not list(tmp_path.glob("transitions.log.stale-*"))


def test_set_aside_names_never_collide(tmp_path, monkeypatch):
    """Damaged logs set aside within one clock tick: every one survives under its own name."""
    monkeypatch.setattr(persistence_files.time, "time_ns", lambda: 1_700_000_000_123_456_789)  # a clock that stands still
    for _ in range(3):
        (tmp_path / P.LOG_NAME).write_bytes(b"not a log")
        TransitionLog(tmp_path, FP).open()
    names = [p.name for p in tmp_path.glob("transitions.log.damaged-*")]
    assert len(names) == 3 and len(set(names)) == 3
    assert any(name.endswith(".123456789-2") for name in names)


def test_set_aside_works_without_hard_links(tmp_path, monkeypatch):
    """On a file system without hard links the damaged file is copied and a whole log renamed (here: an empty one)."""

    def no_links(*args, **kwargs):
        raise OSError(errno.EPERM, "Operation not permitted")

    original = _write_log(tmp_path, _records(20))
    damaged = bytearray(original)
    damaged[_offset(5) + 30] ^= 1
    (tmp_path / P.LOG_NAME).write_bytes(damaged)
    monkeypatch.setattr(persistence_files.os, "link", no_links)
    log = TransitionLog(tmp_path, FP)
    assert len(log.open()) == 19 and log.damaged_copy is not None and log.damaged_copy.read_bytes() == bytes(damaged)
    log.close()
    (tmp_path / P.LOG_NAME).write_bytes(b"")
    again = TransitionLog(tmp_path, FP)
    assert again.open() == [] and again.moved_aside is not None and again.moved_aside.name.startswith("transitions.log.damaged-")
    again.close()


# ------------------------------------------------------------------- symbolic links


def test_planted_symlinks_are_replaced_never_written_through(tmp_path):
    state = tmp_path / "state"
    state.mkdir(mode=0o700)
    outside = {name: tmp_path / f"outside_{name}" for name in ("map", "snap", "snaptmp", "logtmp")}
    for p in outside.values():
        p.write_text("precious")
    (state / "map.yaml").symlink_to(outside["map"])
    (state / "estimate.json").symlink_to(outside["snap"])
    (state / "estimate.json.tmp").symlink_to(outside["snaptmp"])
    (state / "transitions.log.tmp").symlink_to(outside["logtmp"])
    assert read_snapshot(state, FP) is None  # not read through the link either
    write_map(state, designed_map())
    write_snapshot(state, {"version": SNAPSHOT_VERSION, "map_sha256": FP.hex()})
    log = TransitionLog(state, FP)
    log.open()
    log.append(_records(3))
    (state / "transitions.log.tmp").symlink_to(outside["logtmp"])
    log.rewrite(_records(2))  # compaction with a planted temporary
    log.append([_record(2)])
    log.close()
    assert all(p.read_text() == "precious" for p in outside.values())
    for name in ("map.yaml", "estimate.json", "transitions.log"):
        assert (state / name).is_file() and not (state / name).is_symlink()
    assert load_map(state / "map.yaml").tile_names == designed_map().tile_names
    assert read_snapshot(state, FP) == {"version": SNAPSHOT_VERSION, "map_sha256": FP.hex()}
    assert decode_records((state / "transitions.log").read_bytes())[0] == _records(3)
    assert not (state / "estimate.json.tmp").exists() and not (state / "transitions.log.tmp").exists()


def test_a_symlinked_log_is_moved_aside_and_its_target_left_alone(tmp_path):
    target = tmp_path / "outside.log"
    target.write_bytes(_write_log(tmp_path, _records(4)))
    os.unlink(tmp_path / P.LOG_NAME)
    (tmp_path / P.LOG_NAME).symlink_to(target)
    before = target.read_bytes()
    log = TransitionLog(tmp_path, FP)
    assert log.open() == []
    assert log.moved_aside is not None and log.moved_aside.is_symlink() and "is a symbolic link" in log.notes[0]
    log.append(_records(2))
    log.close()
    assert target.read_bytes() == before
    assert not (tmp_path / P.LOG_NAME).is_symlink()


def test_failed_atomic_write_leaves_no_temporary_and_the_old_file(tmp_path, monkeypatch):
    atomic_write(tmp_path / "estimate.json", b"old")

    def failing_fsync(fd: int) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(persistence_files.os, "fsync", failing_fsync)
    with pytest.raises(OSError):
        atomic_write(tmp_path / "estimate.json", b"new")
    monkeypatch.undo()
    assert (tmp_path / "estimate.json").read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["estimate.json"]


# ------------------------------------------------------------------- full disk


def _fill(directory: Path) -> Path:
    """Fill the file system of ``directory``; returns the filler file."""
    filler = directory / "filler"
    with open(filler, "wb", buffering=0) as f:
        with contextlib.suppress(OSError):
            while True:
                f.write(b"\0" * 4096)
        with contextlib.suppress(OSError):
            while True:
                f.write(b"\0")
    return filler


def test_a_full_disk_keeps_records_in_memory_reports_and_retries(tmp_path):
    with _tmpfs(tmp_path / "small", "size=64k") as small:
        log = TransitionLog(small, FP, retry_period=0.0)
        assert log.open() == []
        log.append(_records(10))
        log.sync()
        filler = _fill(small)
        accepted = 10
        while not log.error:  # until the file needs a block the disk no longer has
            log.append([_record(accepted)])
            accepted += 1
            assert accepted < 10_000, "the disk never filled"
        for _ in range(200):  # the node keeps accepting on the full disk
            log.append([_record(accepted)])
            accepted += 1
        log.sync()
        assert "No space left on device" in log.error and log.pending > 200
        on_disk = decode_records((small / P.LOG_NAME).read_bytes())[0]
        assert on_disk == _records(len(on_disk))  # what was written stays, in order
        filler.unlink()
        log.sync()
        assert log.error == "" and log.pending == 0
        log.close()
        again = TransitionLog(small, FP)
        assert again.open() == _records(accepted) and again.notes == []
        again.close()


def test_a_full_disk_before_the_log_exists(tmp_path):
    """A (re)start on a full disk: no header can be written; records wait in memory."""
    with _tmpfs(tmp_path / "small", "size=64k") as small:
        filler = _fill(small)
        log = TransitionLog(small, FP, retry_period=0.0)
        assert log.open() == []
        assert "No space left on device" in log.error
        log.append(_records(5))
        assert log.pending == 5
        assert not (small / "transitions.log.tmp").exists()
        filler.unlink()
        log.sync()
        assert (log.error, log.pending) == ("", 0)
        log.close()
        assert decode_records((small / P.LOG_NAME).read_bytes())[0] == _records(5)


def test_reset_and_compaction_on_a_full_disk(tmp_path):
    with _tmpfs(tmp_path / "small", "size=64k") as small:
        log = TransitionLog(small, FP, retry_period=0.0)
        log.open()
        log.append(_records(100))
        filler = _fill(small)
        log.rewrite(_records(50, first=50))  # compaction: no room for the new file
        assert "No space left on device" in log.error and log.pending == 50
        assert decode_records((small / P.LOG_NAME).read_bytes())[0] == _records(100)  # old log intact
        assert not (small / "transitions.log.tmp").exists()
        log.rewrite([])  # reset: truncated in place, which needs no space
        assert (log.error, log.pending) == ("", 0)
        assert (small / P.LOG_NAME).read_bytes() == MAGIC + FP
        log.close()
        filler.unlink()


def test_snapshot_on_a_full_disk_fails_cleanly(tmp_path):
    with _tmpfs(tmp_path / "small", "size=64k") as small:
        write_snapshot(small, {"version": SNAPSHOT_VERSION, "map_sha256": FP.hex(), "n": 1})
        filler = _fill(small)
        with pytest.raises(OSError) as info:
            write_snapshot(small, {"version": SNAPSHOT_VERSION, "map_sha256": FP.hex(), "pad": "x" * 20_000})
        assert info.value.errno == errno.ENOSPC
        assert read_snapshot(small, FP) == {"version": SNAPSHOT_VERSION, "map_sha256": FP.hex(), "n": 1}
        assert not (small / "estimate.json.tmp").exists()
        filler.unlink()


# ------------------------------------------------------------------- fuzz


def _mutations(data: bytes, rng: random.Random):
    """Seeded byte mutations and truncations of a log: (kind, bytes, damaged byte range)."""
    n = len(data)
    for _ in range(300):
        kind = rng.choice(["flip", "flips", "truncate", "insert", "delete", "zero", "duplicate", "tags"])
        at = rng.randrange(n)
        if kind == "flip":
            b = bytearray(data)
            b[at] ^= rng.randrange(1, 256)
            yield kind, bytes(b), (at, at + 1)
        elif kind == "flips":
            b = bytearray(data)
            spots = sorted(rng.randrange(n) for _ in range(rng.randrange(2, 20)))
            for s in spots:
                b[s] ^= rng.randrange(1, 256)
            yield kind, bytes(b), (spots[0], spots[-1] + 1)
        elif kind == "truncate":
            yield kind, data[:at], (at, n)
        elif kind == "insert":
            yield kind, data[:at] + rng.randbytes(rng.randrange(1, 200)) + data[at:], (at, n)
        elif kind == "delete":
            yield kind, data[:at] + data[at + rng.randrange(1, 300) :], (at, n)
        elif kind == "zero":
            k = rng.randrange(1, 500)
            yield kind, data[:at] + bytes(min(k, n - at)) + data[at + k :], (at, at + k)
        elif kind == "duplicate":
            k = rng.randrange(1, 400)
            yield kind, data[: at + k] + data[at : at + k] + data[at + k :], (at, n)
        else:  # many length tags: the worst case of resynchronisation
            k = rng.randrange(1, 200)
            yield kind, data[:at] + persistence_records._V2.length_tag * k + data[at:], (at, n)


@pytest.mark.timeout(60)
def test_fuzzed_logs_give_only_intact_records(tmp_path, monkeypatch):
    n = 300
    original = _write_log(tmp_path, _records(n))
    monkeypatch.setattr(persistence_files.os, "fsync", lambda fd: None)  # durability is not under test here, only content
    rng = random.Random(12)
    kinds = set()
    for i, (kind, data, (lo, hi)) in enumerate(_mutations(original, rng)):
        kinds.add(kind)
        case = tmp_path / f"case{i}"
        case.mkdir()
        (case / P.LOG_NAME).write_bytes(data)
        log = TransitionLog(case, FP)
        traced = i % 10 == 0  # memory is measured on every tenth case (tracing is slow)
        if traced:
            tracemalloc.start()
        try:
            records = log.open()  # never raises
        finally:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
        log.close()
        assert not traced or peak < 20 * len(data) + 200_000, (kind, peak)
        for r in records:  # only records whose checksum holds
            assert r == _record(r.seq) and encode_record(r) in data, kind
        if lo >= HEADER_SIZE:  # every record entirely before the damage is kept
            intact_before = (lo - HEADER_SIZE) // RECORD_SIZE
            assert records[:intact_before] == _records(intact_before), kind
        first_after = -(-(hi - HEADER_SIZE) // RECORD_SIZE)
        if kind in ("flip", "flips", "zero") and lo >= HEADER_SIZE and first_after < n:  # ... and every one after it
            assert records[first_after - n :] == _records(n - first_after, first_after), kind
        reopened = TransitionLog(case, FP)
        assert reopened.open() == records  # what was recovered is what is on disk now
        assert reopened.skipped_records == 0
        reopened.close()
        scan = scan_records(data)
        assert scan.end <= max(len(data), HEADER_SIZE) and scan.skipped_bytes + scan.torn_bytes <= len(data)
    assert kinds == {"flip", "flips", "truncate", "insert", "delete", "zero", "duplicate", "tags"}


def test_scan_of_arbitrary_bytes_never_raises():
    rng = random.Random(3)
    for _ in range(300):
        data = rng.randbytes(rng.randrange(0, 3000))
        if rng.random() < 0.5:
            data = MAGIC + FP + data
        scan = scan_records(data)
        assert all(encode_record(r) in data for r in scan.records)
        assert scan.torn_bytes < RECORD_SIZE


def test_snapshot_round_trip_is_json(tmp_path):
    write_snapshot(tmp_path, {"version": SNAPSHOT_VERSION, "map_sha256": FP.hex(), "x": [0.1, 1e-300]})
    assert json.loads((tmp_path / "estimate.json").read_text())["x"] == [0.1, 1e-300]
    assert read_snapshot(tmp_path, OTHER_FP) is None


def test_observed_poses_round_trip_through_the_log(tmp_path):
    from irld_ros.core.pairing import ObservedPose

    records = [
        TransitionRecord(i, i, 1, i + 1, 0, 10**9 + i, ObservedPose(0.5 + i, 2.25, 0.3), ObservedPose(1.5 + i, 2.0, 0.0)) for i in range(5)
    ]
    _write_log(tmp_path, records)
    assert TransitionLog(tmp_path, FP).open() == records


def test_a_log_of_the_older_format_is_rewritten_with_every_record(tmp_path):
    import struct
    import zlib

    old = [_record(i) for i in range(30)]
    payloads = [struct.pack("<qqqqqq", r.seq, r.s, r.a, r.s_next, r.episode, r.stamp_ns) for r in old]
    data = persistence_records.MAGIC_V1 + FP + b"".join(struct.pack("<II", 48, zlib.crc32(p)) + p for p in payloads)
    (tmp_path / P.LOG_NAME).write_bytes(data)
    log = TransitionLog(tmp_path, FP)
    assert log.open() == old  # every record, its poses not known
    assert "older IRLDLOG1 format" in log.notes[0] and "rewrote its 30 records" in log.notes[0]
    log.append([_record(30)])
    log.close()
    assert (tmp_path / P.LOG_NAME).read_bytes().startswith(MAGIC)
    assert TransitionLog(tmp_path, FP).open() == [*old, _record(30)]
    kept = [p for p in tmp_path.iterdir() if p.name.startswith(P.LOG_NAME + ".v1-")]
    assert len(kept) == 1 and kept[0].read_bytes() == data


def test_records_with_a_valid_checksum_but_impossible_content_are_skipped_like_damaged_ones(tmp_path):
    """A state outside the map or an action that is none of the five: skipped and counted on opening, the file kept."""
    good = _records(10)
    impossible = [replace(_record(10), s=49), replace(_record(11), a=9), replace(_record(12), s_next=-1)]
    _write_log(tmp_path, good + impossible + _records(3, first=13))
    log = TransitionLog(tmp_path, FP, n_states=49)
    restored = log.open()
    log.close()
    assert [r.seq for r in restored] == list(range(10)) + [13, 14, 15]
    assert log.skipped_records == 3 and log.damaged_copy is not None and log.damaged_copy.exists()
    assert any("impossible for the map" in note for note in log.notes), log.notes
    reopened = TransitionLog(tmp_path, FP, n_states=49)
    assert [r.seq for r in reopened.open()] == [r.seq for r in restored] and reopened.skipped_records == 0
    reopened.close()


@pytest.mark.parametrize("where", [0, 3, 7, 8, 20, 39], ids=lambda w: f"byte{w}")
def test_one_flipped_byte_in_the_header_restores_every_record(tmp_path, where):
    """The 40-byte header (magic + map fingerprint) with one byte flipped is this map's, repaired; the damaged file kept."""
    original = bytearray(_write_log(tmp_path, _records(100)))
    original[where] ^= 0x5A
    (tmp_path / P.LOG_NAME).write_bytes(original)
    log = TransitionLog(tmp_path, FP)
    assert log.open() == _records(100)
    assert log.damaged_copy is not None and log.damaged_copy.read_bytes() == bytes(original)
    assert any("one damaged byte in its header" in note for note in log.notes), log.notes
    log.close()
    again = TransitionLog(tmp_path, FP)
    assert again.open() == _records(100) and not again.notes  # the header on disk is whole again
    again.close()


def test_a_header_two_bytes_off_is_another_maps_and_kept(tmp_path):
    original = bytearray(_write_log(tmp_path, _records(10)))
    original[10] ^= 1
    original[30] ^= 1
    (tmp_path / P.LOG_NAME).write_bytes(original)
    log = TransitionLog(tmp_path, FP)
    assert log.open() == []
    log.close()
    parked = parked_path(tmp_path / P.LOG_NAME, bytes(original[len(MAGIC) : HEADER_SIZE]))
    assert parked.read_bytes() == bytes(original)


def _strict(text: str) -> object:
    def refuse(token: str) -> None:
        raise ValueError(f"{token} is not JSON")

    return json.loads(text, parse_constant=refuse)


def test_a_snapshot_with_stds_not_computed_is_strict_json_and_reads_back_as_nan(tmp_path):
    import numpy as np

    from irld_ros.core.config import EstimatorConfig
    from irld_ros.core.fit import fit_dynamics
    from irld_ros.core.json_file import write_json
    from irld_ros.experiments.calibration import calibration_scenario
    from irld_ros.node.persistence.snapshot import estimate_from_snapshot, estimate_to_snapshot

    sc = calibration_scenario(5000, demos=3, length=6, quick=True)
    est = fit_dynamics(sc.tile_map, EstimatorConfig(uncertainty="none", estimate_beta=False), sc.simulation.transitions)[1]
    assert np.isnan(est.prob_std).all() and np.isnan(est.beta_std)  # the case Python's json writes as NaN
    snap = estimate_to_snapshot(est, last_seq=3, stamp_ns=1, n_transitions=len(sc.simulation.transitions), fingerprint=FP, config={})
    path = write_snapshot(tmp_path, snap)
    stored = _strict(path.read_text())
    assert isinstance(stored, dict) and stored["beta_std"] is None and stored["prob_std"][0][0][0] is None
    back = estimate_from_snapshot(stored)
    assert np.isnan(back.prob_std).all() and np.isnan(back.beta_std) and np.array_equal(back.theta, est.theta)
    result = _strict(write_json(tmp_path / "result.json", {"estimate": est.to_dict(), "x": np.float64("inf")}).read_text())
    assert isinstance(result, dict) and result["x"] is None
