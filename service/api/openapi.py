"""The OpenAPI document: FastAPI's own, plus what it cannot see from the routes — the
problem+json errors and the schemas of bodies a route parses by hand — and `/docs`, the
document in Swagger UI from the app's own vendored copy (no CDN: it works offline)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse
from pydantic import BaseModel

from service.platform.errors import document_problems


def install_openapi(app: FastAPI, components: Mapping[str, type[BaseModel]]) -> None:
    """Wrap `app.openapi` once: the document is built on first use and cached."""
    inner = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = inner()
            schemas = schema.setdefault("components", {}).setdefault("schemas", {})
            for name, model in components.items():
                schemas[name] = model.model_json_schema(ref_template="#/components/schemas/{model}")
            app.openapi_schema = document_problems(schema)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title=f"{app.title} API",
            swagger_js_url=f"{SWAGGER_UI}/swagger-ui-bundle.js",
            swagger_css_url=f"{SWAGGER_UI}/swagger-ui.css",
            swagger_favicon_url="data:,",
        )


#: Where the dashboard's static route serves the vendored Swagger UI.
SWAGGER_UI = "/dashboard/static/vendor/swagger-ui"
