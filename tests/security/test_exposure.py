"""Finding 13: nothing about the arm or the API without a token, the headers a browser
needs to keep the page from being framed or misread, and answers that say what is
allowed."""

from __future__ import annotations

import pytest

from tests.backend.api.conftest import Api


@pytest.mark.parametrize("path", ["/docs", "/openapi.json", "/redoc", "/api/v1/openapi.json"])
def test_the_api_description_needs_a_token(api: Api, path: str) -> None:
    response = api.client.get(path)
    assert response.status_code in (401, 404), (path, response.status_code)
    assert "paths" not in response.text


def test_the_api_description_is_there_for_a_token(api: Api) -> None:
    document = api.get("/openapi.json", "viewer").json()
    assert "/api/v1/stop" in document["paths"]


def test_health_tells_nothing_about_the_arm(api: Api) -> None:
    body = api.get("/health", None).json()
    assert set(body) == {"status", "link", "loop"}
    assert "ENABLED" not in str(body) and "DISABLED" not in str(body)


@pytest.mark.parametrize("path", ["/", "/api/v1/health", "/api/v1/state"])
def test_every_answer_carries_the_browser_headers(api: Api, path: str) -> None:
    headers = api.client.get(path, headers=api.headers("viewer")).headers
    assert headers["x-frame-options"] == "DENY"
    assert headers["x-content-type-options"] == "nosniff"
    policy = headers["content-security-policy"]
    assert "frame-ancestors 'none'" in policy and "script-src 'self'" in policy


@pytest.mark.parametrize("path", ["/index.html", "/js/main.js"])
def test_a_wrong_method_says_which_are_allowed(api: Api, path: str) -> None:
    response = api.client.request("PUT", path, headers=api.headers("viewer"))
    assert response.status_code == 405
    assert response.headers["allow"] == "GET, HEAD"


def test_the_schema_of_every_answer_is_valid_openapi(api: Api) -> None:
    """Tuples as prefixItems inside items were invalid for OpenAPI 3.0 readers: answers
    use plain two-item arrays."""
    document = api.get("/openapi.json", "viewer").json()
    assert "prefixItems" not in str(document["components"]["schemas"]["EpipolarOut"])
