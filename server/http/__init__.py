"""HTTP hardening and the API's contract: :mod:`~server.http.limits` (body and upload limits
checked before a body is read), :mod:`~server.http.timeouts` (deadlines for slow clients),
:mod:`~server.http.headers` (security headers and the pages' content security policy),
:mod:`~server.http.contract` (the OpenAPI document as the API is) and
:mod:`~server.http.api_docs` (Swagger UI from local assets, behind the login)."""
