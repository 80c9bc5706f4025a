"""One way to page every list: ``limit`` and ``offset`` with the same bounds, and headers
that say how much there is.

A list answers a bare JSON array (what clients and the pages already read) and, beside it::

    X-Total-Count: 2345                              rows matching the filters, all pages
    Link: </api/v1/sessions?limit=100&offset=200>; rel="next",
          </api/v1/sessions?limit=100&offset=0>; rel="prev",
          </api/v1/sessions?limit=100&offset=0>; rel="first",
          </api/v1/sessions?limit=100&offset=2300>; rel="last"

(RFC 8288 web links; ``next`` only while rows are left, ``prev`` only past the first page).
The targets are relative references (the request's path and query with ``offset`` moved),
resolved against the request's own URL, so a proxy's host or scheme never needs trusting.
"""

from __future__ import annotations

from typing import Annotated
from urllib.parse import urlencode

from fastapi import Query, Request, Response

DEFAULT_LIMIT = 100
MAX_LIMIT = 1000

Limit = Annotated[int, Query(ge=1, le=MAX_LIMIT,
                             description=f"rows per page (default {DEFAULT_LIMIT}, at most "
                                         f"{MAX_LIMIT}); X-Total-Count and Link tell the rest")]
Offset = Annotated[int, Query(ge=0, le=2**31 - 1, description="rows skipped")]

PAGE_HEADERS = {
    "X-Total-Count": {"description": "rows matching the filters, over all pages",
                      "schema": {"type": "integer"}},
    "Link": {"description": 'RFC 8288 links to the rel="next", "prev", "first" and "last" '
                            "pages", "schema": {"type": "string"}},
}
#: ``responses=`` of a list route: the headers documented on its 200 answer.
PAGED = {200: {"headers": PAGE_HEADERS}}


def page_links(path: str, query: list[tuple[str, str]], total: int, limit: int,
               offset: int) -> str:
    """The ``Link`` header's value for the page at ``offset`` of ``total`` rows."""
    kept = [(k, v) for k, v in query if k not in ("limit", "offset")]

    def url(off: int) -> str:
        return f"{path}?{urlencode([*kept, ('limit', str(limit)), ('offset', str(off))])}"

    last = max(0, (total - 1) // limit * limit)
    links = []
    if offset + limit < total:
        links.append(f'<{url(offset + limit)}>; rel="next"')
    if offset > 0:
        links.append(f'<{url(max(0, min(offset - limit, last)))}>; rel="prev"')
    links.append(f'<{url(0)}>; rel="first"')
    links.append(f'<{url(last)}>; rel="last"')
    return ", ".join(links)


def set_page_headers(request: Request, response: Response, total: int, limit: int,
                     offset: int) -> None:
    response.headers["X-Total-Count"] = str(int(total))
    response.headers["Link"] = page_links(request.url.path,
                                          list(request.query_params.multi_items()),
                                          int(total), limit, offset)


def page_of(request: Request, response: Response, rows: list, limit: int, offset: int
            ) -> list:
    """One page of a list the store gives whole (a few rows: users, robots, a subject's
    profile versions, a robot's checks), with the same headers as the paged queries."""
    set_page_headers(request, response, len(rows), limit, offset)
    return rows[offset:offset + limit]
