"""The API's own documentation page at ``/docs``, built from its OpenAPI document.

FastAPI's Swagger UI loads its script and style from a CDN; the service loads nothing
from outside, so ``/docs`` is this page instead: every operation (method, path, summary,
the first paragraph of its description), grouped by tag, rendered on the server with no
script, and a link to the machine-readable ``/openapi.json``. The documentation site's
API page (``docs/api.md``) is rendered from the same :func:`operations`.
"""

from __future__ import annotations

import html
from typing import Any

__all__ = ["METHODS", "Operation", "docs_page", "operations"]

#: The HTTP methods listed, in this order.
METHODS = ("get", "post", "put", "patch", "delete")

#: (method, path, summary, first paragraph of the description).
Operation = tuple[str, str, str, str]


def operations(document: dict[str, Any]) -> dict[str, list[Operation]]:
    """Every operation of an OpenAPI ``document``, by its first tag (``other`` if none)."""
    groups: dict[str, list[Operation]] = {}
    for path, item in document.get("paths", {}).items():
        for method in METHODS:
            operation = item.get(method)
            if operation is None:
                continue
            tag = (operation.get("tags") or ["other"])[0]
            summary = operation.get("summary") or operation.get("operationId", "")
            about = (operation.get("description") or "").strip().split("\n\n")[0]
            groups.setdefault(tag, []).append((method.upper(), path, summary, about))
    return {tag: groups[tag] for tag in sorted(groups)}


def docs_page(document: dict[str, Any]) -> str:
    """The self-contained HTML page of ``document`` (no script, no outside resource)."""
    info = document.get("info", {})
    title = html.escape(f"{info.get('title', 'API')} {info.get('version', '')}".strip())
    sections = []
    for tag, rows in operations(document).items():
        body = "".join(
            f"<tr><td><code>{html.escape(m)}</code></td><td><code>{html.escape(p)}</code></td>"
            f"<td>{html.escape(s)}</td><td>{html.escape(' '.join(a.split()))}</td></tr>"
            for m, p, s, a in rows
        )
        sections.append(
            f"<h2>{html.escape(tag)}</h2><table><thead><tr><th>method</th><th>path</th>"
            f"<th>summary</th><th>description</th></tr></thead><tbody>{body}</tbody></table>"
        )
    about = html.escape(" ".join(str(info.get("description", "")).split("\n\n")[0].split()))
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title} - API</title>
<style>
body {{ font-family: sans-serif; margin: 2em; color: #222; max-width: 70em; }}
table {{ border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }}
th, td {{ border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: left;
  vertical-align: top; }}
</style></head><body>
<h1>{title}</h1>
<p>{about}</p>
<p>Every request but <code>/healthz</code> and these pages needs an API key:
<code>Authorization: Bearer &lt;key&gt;</code>. The machine-readable document, with every
field, type and bound: <a href="/openapi.json">/openapi.json</a>.</p>
{"".join(sections)}
</body></html>
"""
