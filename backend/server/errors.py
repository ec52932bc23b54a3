"""Domain errors -> HTTP responses, in one place (registered by :func:`backend.server.app.create_app`).

Routers raise these (or let them through from the domain code); the answer is the same as an
``HTTPException(status, detail)``: ``{"detail": ...}`` with

========================================================  ======  ==============================
error                                                     status  detail
========================================================  ======  ==============================
:class:`~backend.sessions.errors.Conflict` (and           409     its detail
:class:`~backend.sessions.manager.CaptureBusy`)
:class:`~backend.live.wizard.WizardError`                 409     its message
:class:`~fusion.calibration.result.CalibrationRefused`    409     ``{"message", "step", "node"}``
:class:`~backend.sessions.errors.Invalid`                 422     its detail
:class:`~backend.sessions.errors.NotFound`                404     its detail
:class:`~backend.sessions.store.SessionNotFound`          404     ``no session '<id>'; ...``
:class:`~backend.sessions.processing.UnknownActor`        404     its message
:class:`~backend.sessions.errors.StorageError` (and         507     why the disk refused, what to do
:class:`~backend.sessions.recorder.RecorderError`)
an ``OSError`` of a disk that refuses writes (ENOSPC,     507     the same
EDQUOT, EROFS, EACCES, EPERM), wherever it comes from
========================================================  ======  ==============================

Request bodies are checked before the route runs (:mod:`backend.server.strict_json`): 415 for a
body that is not ``application/json``, 422 (the field named in ``loc``) for NaN, Infinity, a
number out of range or a lone surrogate.
"""

from __future__ import annotations

from collections.abc import Callable

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from backend.live.wizard import WizardError
from backend.sessions.errors import (
    Conflict,
    Invalid,
    NotFound,
    StorageError,
    describe_storage_error,
    is_storage_error,
)
from backend.sessions.processing import UnknownActor
from backend.sessions.store import SessionNotFound
from fusion.calibration.result import CalibrationRefused

__all__ = ["ERRORS", "install_error_handlers"]

#: error class -> (HTTP status, the ``detail`` of the answer)
ERRORS: dict[type[Exception], tuple[int, Callable[[Exception], object]]] = {
    Conflict: (409, lambda e: e.detail),
    WizardError: (409, str),
    CalibrationRefused: (409, lambda e: {"message": str(e), "step": e.step, "node": e.node}),
    Invalid: (422, lambda e: e.detail),
    NotFound: (404, lambda e: e.detail),
    SessionNotFound: (404, lambda e: f"no session {e.args[0]!r}; GET /api/sessions lists them"),
    UnknownActor: (404, str),
    StorageError: (507, lambda e: e.detail),
}


def install_error_handlers(app: FastAPI) -> None:
    """Answer every error of :data:`ERRORS` with its status and ``{"detail": ...}``."""
    for cls, (status, detail) in ERRORS.items():
        app.add_exception_handler(cls, _handler(status, detail))
    app.add_exception_handler(OSError, _os_error)


async def _os_error(request: Request, exc: OSError) -> JSONResponse:
    """A disk that refuses a write, from anywhere: 507 with what to do; other OSErrors are bugs (500)."""
    if is_storage_error(exc):
        return JSONResponse({"detail": describe_storage_error(exc)}, status_code=507)
    raise exc


def _handler(status: int, detail: Callable[[Exception], object]):
    async def handle(request: Request, exc: Exception) -> JSONResponse:
        return JSONResponse({"detail": detail(exc)}, status_code=status)

    return handle
