"""The API docs at ``/docs``: Swagger UI from local assets, behind the dashboard's login.

FastAPI's own ``/docs`` loads Swagger UI from a CDN and needs no login; here it is off,
and this module serves the same UI from the files web/build.mjs copies from npm's
``swagger-ui-dist`` 5.x (``/docs/assets/...``; 4.x cannot draw an OpenAPI 3.1 document)
to a logged-in user only (no session cookie: ``303`` to ``/login?next=/docs``). The page
has no inline script (the start-up is ``/docs/assets/talus-docs.js``), so it passes the
pages' Content-Security-Policy. The start-up script fetches the bearer token of the
session (``GET /web/token``) and sends it with every "Try it out" request.

``TALUS_API_DOCS=false`` turns ``/docs`` and ``/openapi.json`` off (404) in production.
"""

from __future__ import annotations

from pathlib import Path
from urllib.parse import quote

from fastapi import APIRouter, FastAPI, HTTPException, Request
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse, Response

ASSETS = ("swagger-ui.css", "swagger-ui-bundle.js", "swagger-ui-standalone-preset.js",
          "favicon-32x32.png")
INIT_JS = """\
(async () => {
  let token = null;
  try {
    const r = await fetch("/web/token", {credentials: "same-origin"});
    if (r.ok) token = (await r.json()).access_token;
  } catch (e) { /* not logged in: the Authorize button still works */ }
  window.ui = SwaggerUIBundle({
    url: "/openapi.json", dom_id: "#swagger-ui", deepLinking: true,
    presets: [SwaggerUIBundle.presets.apis, SwaggerUIStandalonePreset],
    layout: "BaseLayout",
    requestInterceptor: (req) => {
      if (token && !req.headers.Authorization) req.headers.Authorization = "Bearer " + token;
      return req;
    },
  });
})();
"""
PAGE = """<!doctype html>
<html lang="en">
<head>
  <meta charset="utf-8">
  <title>Talus API</title>
  <link rel="icon" href="/docs/assets/favicon-32x32.png">
  <link rel="stylesheet" href="/docs/assets/swagger-ui.css">
</head>
<body>
  <div id="swagger-ui"></div>
  <script src="/docs/assets/swagger-ui-bundle.js"></script>
  <script src="/docs/assets/swagger-ui-standalone-preset.js"></script>
  <script src="/docs/assets/talus-docs.js"></script>
</body>
</html>
"""


#: Swagger UI 5.x bundled from npm (``swagger-ui-dist``, web/build.mjs): it renders the
#: OpenAPI 3.1 document FastAPI writes; the Python ``swagger-ui-bundle`` package ships 4.x,
#: which does not, and is only a fallback for a checkout whose web assets are not built.
BUNDLED = Path(__file__).resolve().parents[2] / "web" / "static" / "vendor" / "swagger-ui"


def _assets_dir() -> Path | None:
    if (BUNDLED / "swagger-ui-bundle.js").is_file():
        return BUNDLED
    try:
        import swagger_ui_bundle
    except ModuleNotFoundError:
        return None
    return Path(swagger_ui_bundle.swagger_ui_path)


def _logged_in(request: Request) -> bool:
    from server.dashboard.cookie_auth import cookie_user
    return cookie_user(request) is not None


def router(settings) -> APIRouter:
    r = APIRouter(include_in_schema=False)

    def enabled() -> None:
        if not settings.api_docs:
            raise HTTPException(404, "the API docs are turned off (TALUS_API_DOCS)")

    @r.get("/docs")
    def docs(request: Request):
        enabled()
        if not _logged_in(request):
            return RedirectResponse(f"/login?next={quote('/docs', safe='')}", status_code=303)
        return HTMLResponse(PAGE, headers={"Cache-Control": "no-store"})

    @r.get("/docs/assets/{name}")
    def asset(name: str, request: Request):
        enabled()
        if name == "talus-docs.js":
            return Response(INIT_JS, media_type="application/javascript")
        folder = _assets_dir()
        if name not in ASSETS or folder is None or not (folder / name).is_file():
            raise HTTPException(404, "no such asset")
        return FileResponse(folder / name)

    return r


def install(app: FastAPI, settings) -> None:
    app.state.talus_web_settings = getattr(app.state, "talus_web_settings", settings)
    app.include_router(router(settings))
