"""``GET /docs``: the interactive API reference (Swagger UI) from files bundled with the server.

FastAPI's own ``/docs`` loads Swagger UI's script and style from a CDN inside the logged-in
origin (and is blank offline), and ``/redoc`` does the same: both are off (``docs_url=None``,
``redoc_url=None``). Here the page loads ``/docs/assets/...`` from ``backend/data/apidocs/``
(``swagger-ui-dist`` 5, its licence and version in that folder's ``README.md``), with Swagger
UI's validator badge off (it would fetch an image from validator.swagger.io), and takes
``?token=`` out of its own address once loaded, as the other pages do.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI, HTTPException
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse

from backend.server.auth import STRIP_TOKEN_JS

__all__ = ["ASSETS", "install_api_docs"]

#: the bundled Swagger UI files
ASSETS = Path(__file__).resolve().parents[1] / "data" / "apidocs"
SERVED = {
    "swagger-ui-bundle.js": "application/javascript",
    "swagger-ui.css": "text/css; charset=utf-8",
    "favicon-32x32.png": "image/png",
}


def install_api_docs(app: FastAPI, title: str) -> None:
    """Add ``GET /docs`` and ``GET /docs/assets/{name}`` to ``app`` (created with ``docs_url=None``)."""

    @app.get("/docs", include_in_schema=False)
    def api_docs() -> HTMLResponse:
        page = get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{title}: API",
            swagger_js_url="/docs/assets/swagger-ui-bundle.js",
            swagger_css_url="/docs/assets/swagger-ui.css",
            swagger_favicon_url="/docs/assets/favicon-32x32.png",
            swagger_ui_parameters={"validatorUrl": None},
        )
        html = page.body.decode().replace("</head>", f"<script>{STRIP_TOKEN_JS}</script>\n</head>", 1)
        return HTMLResponse(html, headers={"Cache-Control": "no-cache", "Referrer-Policy": "same-origin"})

    @app.get("/docs/assets/{name}", include_in_schema=False)
    def api_docs_asset(name: str) -> FileResponse:
        if name not in SERVED or not (ASSETS / name).is_file():
            raise HTTPException(404, f"no API docs asset {name!r}")
        return FileResponse(
            ASSETS / name, media_type=SERVED[name], headers={"Cache-Control": "max-age=86400"}
        )
