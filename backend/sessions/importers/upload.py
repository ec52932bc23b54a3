"""A recording uploaded as a zip (``POST /api/sessions/import``): unpacked safely into a temporary
folder, imported (:func:`backend.sessions.importers.import_recording`), the folder removed.

The zip may hold the recording at its top or in one folder (as a folder is zipped). Refused with
:class:`~backend.sessions.importers.recording.ImportFailed`: not a zip, an entry with an absolute
path, ``..`` or a link, more than :data:`MAX_ENTRIES` entries or :data:`MAX_UNPACKED_BYTES` unpacked
(a zip bomb). Messages name the files as they are in the zip.
"""

from __future__ import annotations

import io
import stat
import tempfile
import zipfile
from pathlib import Path, PurePosixPath

from backend.sessions.importers.recording import ImportFailed
from backend.sessions.store import SessionStore

__all__ = ["MAX_ENTRIES", "MAX_UNPACKED_BYTES", "import_zip"]

MAX_ENTRIES = 10_000
MAX_UNPACKED_BYTES = 512 * 1024 * 1024


def _unpack(data: bytes, dest: Path) -> None:
    try:
        z = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile:
        raise ImportFailed("the upload is not a zip file; zip the recording's folder and send that") from None
    with z:
        infos = z.infolist()
        if len(infos) > MAX_ENTRIES:
            raise ImportFailed(f"the zip holds {len(infos)} entries, over {MAX_ENTRIES}")
        if sum(i.file_size for i in infos) > MAX_UNPACKED_BYTES:
            raise ImportFailed(
                f"the zip unpacks to over {MAX_UNPACKED_BYTES // 2**20} MB; import it with imucap import"
            )
        for info in infos:
            p = PurePosixPath(info.filename.replace("\\", "/"))
            if p.is_absolute() or ".." in p.parts or stat.S_ISLNK(info.external_attr >> 16):
                raise ImportFailed(
                    f"the zip entry {info.filename!r} points outside the zip; zip the folder again"
                )
            if info.is_dir():
                continue
            target = dest.joinpath(*p.parts)
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                target.write_bytes(z.read(info))
            except (zipfile.BadZipFile, OSError, EOFError) as exc:
                raise ImportFailed(f"the zip entry {info.filename!r} cannot be read ({exc})") from None


def _recording_root(top: Path) -> Path:
    """``top``, or its only folder if it holds nothing else (a zipped folder)."""
    entries = [p for p in top.iterdir() if p.name != "__MACOSX"]
    if len(entries) == 1 and entries[0].is_dir():
        return entries[0]
    return top


def import_zip(store: SessionStore, data: bytes, *, fmt: str | None = None, name: str | None = None) -> dict:
    """Import the recording in the zip ``data`` as a new session; returns its meta."""
    from backend.sessions.importers import import_recording

    with tempfile.TemporaryDirectory(prefix="imucap-import-") as tmp:
        top = Path(tmp)
        _unpack(data, top)
        root = _recording_root(top)
        try:
            return import_recording(
                store, root, fmt=fmt, name=name or root.name if root != top else name or "import"
            )
        except ImportFailed as exc:
            raise ImportFailed(str(exc).replace(str(top) + "/", "").replace(str(top), "the zip")) from None
