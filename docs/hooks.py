"""MkDocs hooks (``hooks:`` in mkdocs.yml): the service's OpenAPI document, built offline.

At build time the FastAPI application is created with :func:`app.main.create_app` on a
temporary SQLite database and data directory (nothing is migrated, served or fetched), and
its OpenAPI document is

- added to the site as ``openapi.json`` (a generated file, so links to it are checked), and
- rendered into ``api.md`` in place of the ``<!-- openapi-paths -->`` marker: every path
  and method with its summary and the first paragraph of its description, grouped by tag.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files
from mkdocs.structure.pages import Page

MARKER = "<!-- openapi-paths -->"

_cache: dict[str, Any] = {}


def openapi_document() -> dict[str, Any]:
    """The service's OpenAPI document, from an application on a throw-away database."""
    if "doc" not in _cache:
        from app.main import create_app
        from app.settings import Settings

        with tempfile.TemporaryDirectory(prefix="pumpsched-docs-") as tmp:
            root = Path(tmp)
            settings = Settings(database_url=f"sqlite:///{root / 'docs.db'}", data_dir=root)
            application = create_app(settings)
            _cache["doc"] = application.openapi()
            application.state.engine.dispose()
    document: dict[str, Any] = _cache["doc"]
    return document


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def paths_markdown(document: dict[str, Any]) -> str:
    """Every path and method of ``document`` with its summary, one table per tag
    (:func:`app.apidocs.operations`, which the service's own ``/docs`` page renders too).

    The description column holds the first paragraph of the operation's description (the
    route's docstring).
    """
    from app.apidocs import operations

    groups = operations(document)
    lines: list[str] = []
    for tag in sorted(groups):
        lines += [f"## {tag}", "", "| method | path | summary | description |", "|---|---|---|---|"]
        lines += [f"| {m} | `{p}` | {_cell(s)} | {_cell(a)} |" for m, p, s, a in groups[tag]]
        lines.append("")
    count = sum(len(rows) for rows in groups.values())
    info = document.get("info", {})
    head = (
        f"{count} operations on {len(document.get('paths', {}))} paths, "
        f"{info.get('title', '')} {info.get('version', '')} (OpenAPI {document.get('openapi')})."
    )
    return head + "\n\n" + "\n".join(lines)


def on_files(files: Files, *, config: MkDocsConfig) -> Files:
    """Add ``openapi.json`` to the site."""
    content = json.dumps(openapi_document(), indent=1, ensure_ascii=False) + "\n"
    files.append(File.generated(config, "openapi.json", content=content))
    return files


def on_page_markdown(markdown: str, *, page: Page, config: MkDocsConfig, files: Files) -> str:
    """Render the paths into ``api.md``."""
    if page.file.src_uri != "api.md":
        return markdown
    if MARKER not in markdown:
        raise ValueError(f"docs/api.md lost its marker {MARKER}")
    return markdown.replace(MARKER, paths_markdown(openapi_document()))
