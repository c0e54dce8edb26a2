"""The operator dashboard: one page at ``/`` for the control room (:mod:`app.dashboard.routes`).

The page is plain HTML, CSS and an ES module in ``app/dashboard/static/`` (package data);
its charts are inline SVG drawn by that module, so it needs no library and fetches nothing
but this service's own API. The shell holds no data: every data request carries the API
key the operator entered (kept in ``sessionStorage``) or gave in the URL fragment
``/#key=…``.
"""

from __future__ import annotations

from app.dashboard.routes import STATIC_DIR, router

__all__ = ["STATIC_DIR", "router"]
