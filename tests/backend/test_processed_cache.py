"""The processed-results cache: a second download is a file read, byte-identical, and any change
of the session's inputs (calibration, raw file, settings) makes it compute again."""

from __future__ import annotations

import concurrent.futures
import json
import os
import threading
import time

import numpy as np
import pytest

import backend.export.session_files as sessions_router
from backend.sessions import processed_cache
from backend.sessions.calibrations import write_calibrations
from backend.sessions.processed_cache import CACHE_DIR
from backend.sessions.store import SessionStore
from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from fusion.calibration.result import CalibrationResult

SEGMENTS = ("pelvis", "chest", "head", "thigh_l", "shank_l")


@pytest.fixture(scope="module")
def suit_session(tmp_path_factory):
    root = tmp_path_factory.mktemp("sessions")
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=3), segments=SEGMENTS)
    meta = write_session(root, suit, seconds=4.0, name="cache test")
    return root, meta["id"]


@pytest.fixture
def counted(monkeypatch):
    calls = []
    real = sessions_router.process_session

    def counting(*args, **kwargs):
        calls.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(sessions_router, "process_session", counting)
    return calls


def _store(root):
    store = SessionStore(root)
    store.open()
    return store


@pytest.mark.parametrize(("fmt", "table"), [("bvh", "frames"), ("csv", "frames"), ("csv", "samples")])
def test_second_download_is_identical_and_not_recomputed(suit_session, counted, fmt, table):
    root, sid = suit_session
    store = _store(root)
    meta = store.get(sid)
    before = len(counted)
    first = sessions_router.session_file(store, sid, meta, fmt, table=table)
    n = len(counted)
    assert n == before + 1
    second = sessions_router.session_file(store, sid, meta, fmt, table=table)
    assert second == first  # bytes, file name and media type
    assert len(counted) == n, "the second download computed the session again"
    assert len(first.data) > 1000
    store.close()


def test_calibration_raw_and_settings_invalidate(tmp_path, counted):
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=4), segments=SEGMENTS)
    sid = write_session(tmp_path, suit, seconds=3.0, name="invalidate")["id"]
    store = _store(tmp_path)
    folder = store.folder(sid)
    meta = store.get(sid)
    base = sessions_router.session_file(store, sid, meta, "bvh")
    sessions_router.session_file(store, sid, meta, "bvh")
    assert len(counted) == 1

    # a calibration saved with the session: computed again, and it shows in the result
    cal = CalibrationResult.identity(SEGMENTS, SEGMENTS)
    q = np.array(cal.q_segment_sensor, float)
    q[:] = [np.cos(0.4), 0.0, 0.0, np.sin(0.4)]
    write_calibrations(folder, cal.replace(q_segment_sensor=q), {})
    calibrated = sessions_router.session_file(store, sid, meta, "bvh")
    assert len(counted) == 2
    assert calibrated.data != base.data
    sessions_router.session_file(store, sid, meta, "bvh")
    assert len(counted) == 2
    # the old entry is gone: one cached BVH
    assert len(list((folder / CACHE_DIR).glob("*.bin"))) == 1

    # the raw file touched (a new modification time): computed again
    raw = store.raw_path(sid)
    st = raw.stat()
    os.utime(raw, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    sessions_router.session_file(store, sid, meta, "bvh")
    assert len(counted) == 3

    # other settings in meta.json (the actor height): computed again
    fusion = {**meta["fusion"], "height_m": 1.6}
    meta = store.update(sid, fusion=fusion)
    sessions_router.session_file(store, sid, meta, "bvh")
    assert len(counted) == 4
    store.close()


def test_unwritable_cache_still_serves(tmp_path, counted):
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=5), segments=SEGMENTS[:2])
    sid = write_session(tmp_path, suit, seconds=2.0, name="no cache")["id"]
    store = _store(tmp_path)
    (store.folder(sid) / CACHE_DIR).write_text("not a folder")  # the cache cannot be made
    meta = store.get(sid)
    a = sessions_router.session_file(store, sid, meta, "csv")
    b = sessions_router.session_file(store, sid, meta, "csv")
    assert a == b and len(counted) == 2
    store.close()


def test_json_reads_the_raw_file_once(suit_session, monkeypatch):
    root, sid = suit_session
    calls = []
    real = sessions_router.session_skipped

    def counting(*args):
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(sessions_router, "session_skipped", counting)
    store = _store(root)
    meta = store.get(sid)
    a = sessions_router.session_file(store, sid, meta, "json")
    b = sessions_router.session_file(store, sid, meta, "json")
    assert a == b and len(calls) <= 1
    assert b.filename.endswith(".json") and b.media_type == "application/json"
    store.close()


def _cached_bin(store, sid):
    (path,) = (store.folder(sid) / CACHE_DIR).glob("*.bin")
    return path


def test_a_cut_or_corrupt_cached_file_is_made_again(tmp_path, counted, monkeypatch):
    """The cache is not synced to disk; what a crash of the machine could leave (a file cut
    short, or of its length with other bytes, written in another boot) is made again, and an
    intact file of another boot is served after one check of its CRC-32."""
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=6), segments=SEGMENTS[:3])
    sid = write_session(tmp_path, suit, seconds=2.0, name="crash")["id"]
    store = _store(tmp_path)
    meta = store.get(sid)
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(processed_cache.os, "fsync", lambda fd: synced.append(fd) or real_fsync(fd))
    good = sessions_router.session_file(store, sid, meta, "csv")
    assert len(counted) == 1 and synced == [], "a cached CSV was synced to disk"
    path = _cached_bin(store, sid)

    with open(path, "r+b") as f:  # cut short
        f.truncate(len(good.data) // 2)
    assert sessions_router.session_file(store, sid, meta, "csv") == good
    assert len(counted) == 2

    monkeypatch.setattr(processed_cache, "boot_id", lambda: "another boot")
    data = bytearray(path.read_bytes())
    data[100:4196] = bytes(4096)  # a page of zeros, the length kept
    path.write_bytes(bytes(data))
    assert sessions_router.session_file(store, sid, meta, "csv") == good
    assert len(counted) == 3

    monkeypatch.setattr(processed_cache, "boot_id", lambda: "a third boot")
    assert sessions_router.session_file(store, sid, meta, "csv") == good  # intact: served
    assert len(counted) == 3
    assert json.loads(path.with_suffix(".json").read_text())["_boot"] is None  # checked once
    store.close()


def test_two_writers_of_one_cached_file_never_mix_their_bytes(tmp_path):
    """Two makers of the same cached file at once (two downloads, a batch beside the server)
    each write a temporary file of their own: the file served after both is one writer's, whole."""
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=7), segments=SEGMENTS[:3])
    folder = tmp_path / write_session(tmp_path, suit, seconds=1.0, name="race")["id"]
    what = {"format": "test", "table": "race"}
    both_open = threading.Barrier(2)
    chunk, chunks = 4096, 64

    def writer(byte: bytes):
        def write(f) -> dict:
            both_open.wait(timeout=10)  # both writers have their file open before either writes
            for _ in range(chunks):
                f.write(byte * chunk)
                time.sleep(0.0005)  # the two interleave
            return {"by": byte.decode()}

        return processed_cache.cached_path(folder, what, write)

    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        made = [f.result(timeout=30) for f in [pool.submit(writer, b"a"), pool.submit(writer, b"b")]]
    assert all(path is not None for path, _ in made), made
    path, info = processed_cache.cached_path(folder, what, lambda f: pytest.fail("made a third time"))
    data = path.read_bytes()
    assert data == info["by"].encode() * (chunk * chunks), (
        f"mixed: {data.count(b'a')} a, {data.count(b'b')} b"
    )
    assert not list(path.parent.glob("*.tmp")), list(path.parent.glob("*.tmp"))
