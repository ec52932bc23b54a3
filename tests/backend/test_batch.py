"""``imucap batch`` as a real subprocess on a real Dask cluster (a ``dask scheduler`` and two
``dask worker`` processes started here), over a sessions folder of virtual takes with one
corrupt session: the good files are byte for byte ``imucap export``'s, the corrupt one is reported
with its reason and a non-zero exit status, a second run skips what is finished."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
import zipfile

import pytest

from backend.cli import main
from backend.commands.batch import EXIT_FAILED
from backend.export.session_files import session_file
from backend.sessions.processed_cache import clear_cache
from backend.sessions.reprocess import derive_session
from backend.sessions.store import RAW_NAME, SessionStore
from backend.suit.session_writer import write_session
from backend.suit.virtual_suit import SuitParams, VirtualSuit
from backend.testing.dask_cluster import dask_cluster
from fusion.skeleton.segments import BODY_SEGMENTS
from tests.backend.server_harness import ROOT

SECONDS = 3.0
NODES = 4


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """``(sessions folder, [good session ids], corrupt session id)``."""
    sessions = tmp_path_factory.mktemp("batch") / "sessions"
    good = []
    for seed in (1, 2, 3):
        suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=seed), segments=BODY_SEGMENTS[:NODES])
        good.append(write_session(sessions, suit, seconds=SECONDS, name=f"take {seed}")["id"])
    suit = VirtualSuit.from_bvh(params=SuitParams(loop=True, seed=9), segments=BODY_SEGMENTS[:NODES])
    bad = write_session(sessions, suit, seconds=SECONDS, name="damaged take")["id"]
    (sessions / bad / RAW_NAME).write_bytes(b"this is not a raw file" * 100)
    return sessions, good, bad


@pytest.fixture(scope="module")
def cluster():
    with dask_cluster(2) as c:
        yield c


def _batch(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "backend.cli", "batch", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )


def _files(folder) -> dict[str, int]:
    """Every file under ``folder`` -> its modification time, ns."""
    return {str(f.relative_to(folder)): f.stat().st_mtime_ns for f in folder.rglob("*") if f.is_file()}


def _export_default_name(sessions, sid, tmp_path, monkeypatch, *options) -> tuple[str, bytes]:
    """``imucap export`` of session ``sid`` (its folder) with the download's file name, from cold:
    ``(file name, bytes)``."""
    clear_cache(sessions / sid)
    here = tmp_path / f"export-{sid}"
    here.mkdir()
    monkeypatch.chdir(here)
    assert main(["export", str(sessions / sid), *options]) == 0
    (f,) = here.iterdir()
    return f.name, f.read_bytes()


def test_batch_on_a_cluster_equals_export_reports_the_corrupt_session_and_resumes(
    archive, cluster, tmp_path, monkeypatch
):
    sessions, good, bad = archive
    out = tmp_path / "out"
    args = ("export", "--sessions", str(sessions), "--format", "bvh", "--out", str(out))
    run = _batch(*args, "--scheduler", cluster.address, "--workers", "2")
    assert run.returncode == EXIT_FAILED, run.stderr + cluster.logs()
    assert "on 2 workers" in run.stderr
    assert "4/4 sessions, 1 failed" in run.stderr  # the progress bar's last line
    assert "3 written" in run.stderr and "1 failed" in run.stderr
    assert f"{bad}: " in run.stderr and "not an imucap raw file" in run.stderr
    written = {f.name: f.read_bytes() for f in out.iterdir()}
    assert len(written) == 3 and not any(bad in name for name in written)
    for sid in good:
        name, data = _export_default_name(sessions, sid, tmp_path, monkeypatch, "--format", "bvh")
        assert written[name] == data, f"{name} differs from imucap export"

    # a second run skips the finished files; one interrupted mid-write (only its .tmp) is made again
    first = sorted(written)[0]
    (out / first).unlink()
    (out / f"{first}.tmp").write_bytes(b"half a file")
    stats = {f.name: f.stat().st_mtime_ns for f in out.iterdir() if f.suffix == ".bvh"}
    again = _batch(*args, "--scheduler", cluster.address)
    assert again.returncode == EXIT_FAILED, again.stderr
    assert "1 written" in again.stderr and "2 already there" in again.stderr
    assert (out / first).read_bytes() == written[first]
    assert all((out / name).stat().st_mtime_ns == t for name, t in stats.items())


def test_batch_reads_a_zipped_archive_and_writes_to_a_url(archive, cluster, tmp_path, monkeypatch):
    """Sessions and output as fsspec URLs: the archive zipped (read-only, read through fsspec's
    zip file system by each worker), the files written through a ``file://`` URL."""
    sessions, good, bad = archive
    study = tmp_path / "study.zip"
    with zipfile.ZipFile(study, "w") as z:
        for f in sessions.rglob("*"):
            if f.is_file():
                z.write(f, "sessions/" + str(f.relative_to(sessions)))
    source = f"zip://sessions::file://{study}"
    out = tmp_path / "out"
    args = ("export", "--sessions", source, "--format", "bvh", "--out", f"file://{out}")
    run = _batch(*args, "--scheduler", cluster.address)
    assert run.returncode == EXIT_FAILED, run.stderr + cluster.logs()
    assert "4/4 sessions, 1 failed" in run.stderr and "3 written" in run.stderr
    assert f"{bad}: " in run.stderr and "not an imucap raw file" in run.stderr
    written = {f.name: f.read_bytes() for f in out.iterdir()}
    assert len(written) == 3
    for sid in good:
        name, data = _export_default_name(sessions, sid, tmp_path, monkeypatch, "--format", "bvh")
        assert written[name] == data, f"{name} differs from imucap export"
    again = _batch(*args, "--scheduler", cluster.address)
    assert "0 written" in again.stderr and "3 already there" in again.stderr, again.stderr


def test_batch_refuses_a_read_only_or_unknown_url_with_what_to_do(archive, tmp_path, capsys):
    sessions, _, _ = archive
    study = tmp_path / "study.zip"
    with zipfile.ZipFile(study, "w") as z:
        z.writestr("sessions/readme.txt", "a zipped archive")
    base = ["batch", "export", "--format", "bvh", "--sessions"]
    assert main([*base, str(sessions), "--out", f"zip://sessions/x::file://{study}"]) == 2
    assert "that file system is read-only" in capsys.readouterr().err
    assert main([*base, "nope://bucket/archive", "--out", str(tmp_path / "o")]) == 2
    assert "Protocol not known: nope" in capsys.readouterr().err
    if importlib.util.find_spec("s3fs") is None:  # the protocol's package is not installed here
        assert main([*base, "s3://bucket/archive", "--out", str(tmp_path / "o")]) == 2
        assert "Install s3fs" in capsys.readouterr().err


def test_reprocess_on_a_local_cluster_equals_exporting_the_derived_session(archive, tmp_path):
    sessions, good, bad = archive
    out = tmp_path / "out"
    before = _files(sessions)
    run = _batch(
        "reprocess", "--sessions", str(sessions), "--method", "cf", "--format", "csv", "--out", str(out),
        "--workers", "1",
    )  # fmt: skip
    assert run.returncode == EXIT_FAILED, run.stderr
    assert "on 1 workers" in run.stderr and f"{bad}: " in run.stderr
    assert _files(sessions) == before  # the archive is left as it was (no cache of another method)
    copy = tmp_path / "sessions"
    shutil.copytree(sessions, copy)
    store = SessionStore(copy)
    store.open()
    try:
        for sid in good:
            derived = derive_session(
                store, sid, store.get(sid), method="cf", name=None, calibration_session=None, recording=False
            )
            expected = session_file(store, derived["id"], {**derived, "size_bytes": 0}, "csv").data
            (f,) = out.glob(f"*{sid}_cf.csv")
            assert f.read_bytes() == expected
    finally:
        store.close()


def test_batch_refuses_bad_options_with_status_2(archive, tmp_path, capsys):
    sessions, _, _ = archive
    base = ["batch", "reprocess", "--sessions", str(sessions), "--out", str(tmp_path / "o"), "--format"]
    assert main([*base, "bvh"]) == 2
    assert "reprocess needs --method" in capsys.readouterr().err
    assert main([*base, "raw", "--method", "cf"]) == 2
    assert "use batch export --format raw" in capsys.readouterr().err
    assert (
        main(
            ["batch", "export", "--sessions", str(tmp_path), "--out", str(tmp_path / "o"), "--format", "bvh"]
        )
        == 2
    )
    assert "no sessions in" in capsys.readouterr().err


def test_export_of_the_corrupt_session_says_why_without_a_traceback(archive, tmp_path, capsys):
    sessions, _, bad = archive
    out = tmp_path / "x.bvh"
    assert main(["export", str(sessions / bad), "--format", "bvh", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"session {bad}: " in err and "not an imucap raw file" in err and not out.exists()
