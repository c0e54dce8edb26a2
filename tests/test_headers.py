"""Security headers on every response, an API page that loads nothing from outside, and
CORS off unless an allow-list is set."""

from __future__ import annotations

import re

import pytest
from service_support import api_for, migrated_settings

from app.main import CONTENT_SECURITY_POLICY
from app.settings import Settings


def _api(tmp_path, **overrides):
    return api_for(migrated_settings(tmp_path, **overrides))


def test_html_pages_carry_a_csp_and_every_answer_nosniff(tmp_path):
    with _api(tmp_path) as api:
        for path in ("/docs", "/"):
            page = api.get(path, None)
            assert page.status_code == 200, path
            assert page.headers["content-type"].startswith("text/html")
            assert "script-src 'self';" in page.headers["content-security-policy"]
            assert "frame-ancestors 'none'" in page.headers["content-security-policy"]
            assert page.headers["x-content-type-options"] == "nosniff"
        # the service's policy where a page sets none (the dashboard keeps its own)
        assert api.get("/docs", None).headers["content-security-policy"] == (
            CONTENT_SECURITY_POLICY
        )
        data = api.get("/v1/policies")
        assert data.headers["x-content-type-options"] == "nosniff"
        assert "content-security-policy" not in data.headers
        assert api.get("/redoc", None).status_code == 404


def test_the_api_page_loads_nothing_from_outside_and_lists_every_operation(tmp_path):
    with _api(tmp_path) as api:
        page = api.get("/docs", None).text
        schema = api.get("/openapi.json", None).json()
    assert not re.search(r"(src|href)=\"(https?:)?//", page)  # no CDN, no outside link
    assert "<script" not in page
    for path, item in schema["paths"].items():
        for method in item:
            assert f"<code>{method.upper()}</code></td><td><code>{path}</code>" in page


def test_cors_is_off_by_default_and_follows_the_allow_list(tmp_path):
    origin = {"Origin": "https://ops.example.org"}
    with _api(tmp_path / "off") as api:
        answer = api.get("/v1/policies", headers=origin)
        assert "access-control-allow-origin" not in answer.headers
    with _api(tmp_path / "on", cors_origins=["https://ops.example.org"]) as api:
        answer = api.get("/v1/policies", headers=origin)
        assert answer.headers["access-control-allow-origin"] == "https://ops.example.org"
        other = api.get("/v1/policies", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in other.headers


def test_a_bad_cors_origin_is_refused_by_the_settings(tmp_path):
    assert Settings(data_dir=tmp_path, cors_origins="https://a.example/, http://b:8080")\
        .cors_origins == ["https://a.example", "http://b:8080"]  # fmt: skip
    with pytest.raises(ValueError, match=r"CORS origin 'ops\.example\.org': expected scheme://"):
        Settings(data_dir=tmp_path, cors_origins="ops.example.org")
