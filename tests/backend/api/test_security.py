"""Tokens, roles and origins: who gets in, what they may do, and that secrets never leak."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

import backend.api.security as security
from backend.api.security import (
    SUBPROTOCOL,
    Permission,
    Principal,
    Role,
    TokenStore,
    bearer_token,
    generate_tokens,
    origin_allowed,
    own_origins,
    websocket_credentials,
)
from backend.config import ApiConfig, ApiToken
from protocol.errors import ConfigError

ANN = "ann-secret-0123456789"
BOB = "bob-secret-0123456789"
VIC = "vic-secret-0123456789"


def token(name: str, role: str, secret: str) -> ApiToken:
    return ApiToken(name=name, role=role, token=secret)


@pytest.fixture
def store() -> TokenStore:
    return TokenStore(
        [token("ann", "operator", ANN), token("bob", "system", BOB), token("vic", "viewer", VIC)]
    )


@pytest.mark.parametrize(
    ("role", "allowed"),
    [
        (Role.VIEWER, {Permission.READ, Permission.STOP}),
        (
            Role.OPERATOR,
            {Permission.READ, Permission.STOP, Permission.ESTIMATE, Permission.CONTROL},
        ),
        (Role.SYSTEM, set(Permission)),
    ],
)
def test_each_role_has_exactly_its_permissions(role: Role, allowed: set[Permission]) -> None:
    who = Principal("someone", role)
    assert {p for p in Permission if who.may(p)} == allowed


def test_every_role_may_stop() -> None:
    assert all(Principal("x", role).may(Permission.STOP) for role in Role)


def test_roles_are_their_config_strings() -> None:
    assert [r.value for r in Role] == ["viewer", "operator", "system"]
    assert Role("operator") is Role.OPERATOR
    assert f"{Role.SYSTEM}" == "system"


def test_lookup_finds_each_known_token(store: TokenStore) -> None:
    assert store.lookup(ANN) == Principal("ann", Role.OPERATOR)
    assert store.lookup(BOB) == Principal("bob", Role.SYSTEM)
    assert store.lookup(VIC) == Principal("vic", Role.VIEWER)
    assert len(store) == 3
    assert store.names == ["ann", "bob", "vic"]


@pytest.mark.parametrize(
    "candidate", [None, "", "nope", ANN[:-1], ANN + "x", ANN.upper(), " " + ANN, "ännö"]
)
def test_lookup_refuses_unknown_and_empty_tokens(store: TokenStore, candidate: str | None) -> None:
    assert store.lookup(candidate) is None


def test_an_empty_store_knows_nobody() -> None:
    empty = TokenStore([])
    assert len(empty) == 0
    assert empty.names == []
    assert empty.lookup(ANN) is None


def test_duplicate_secret_is_refused_without_showing_it() -> None:
    with pytest.raises(ConfigError, match="'ann' and 'bob' have the same secret") as caught:
        TokenStore([token("ann", "operator", ANN), token("bob", "viewer", ANN)])
    assert ANN not in str(caught.value)


def test_duplicate_name_is_refused() -> None:
    with pytest.raises(ConfigError, match="'ann' is used more than once") as caught:
        TokenStore([token("ann", "operator", ANN), token("ann", "viewer", BOB)])
    assert ANN not in str(caught.value) and BOB not in str(caught.value)


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "tokens.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_from_config_joins_inline_tokens_and_the_file(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        f'[[tokens]]\nname = "bob"\nrole = "system"\ntoken = "{BOB}"\n\n'
        f'[[tokens]]\nname = "vic"\nrole = "viewer"\ntoken = "{VIC}"\n',
    )
    api = ApiConfig(tokens=[token("ann", "operator", ANN)], tokens_file=str(path))
    store = TokenStore.from_config(api)
    assert store.names == ["ann", "bob", "vic"]
    assert store.lookup(VIC) == Principal("vic", Role.VIEWER)


def test_from_config_without_a_file_uses_the_inline_tokens() -> None:
    store = TokenStore.from_config(ApiConfig(tokens=[token("ann", "operator", ANN)]))
    assert store.names == ["ann"]


def test_a_duplicate_between_config_and_file_is_refused(tmp_path: Path) -> None:
    path = write(tmp_path, f'[[tokens]]\nname = "ann2"\nrole = "viewer"\ntoken = "{ANN}"\n')
    api = ApiConfig(tokens=[token("ann", "operator", ANN)], tokens_file=str(path))
    with pytest.raises(ConfigError, match="same secret") as caught:
        TokenStore.from_config(api)
    assert ANN not in str(caught.value)


def test_a_missing_tokens_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError, match=f"tokens file {path} not found"):
        TokenStore.from_config(ApiConfig(tokens_file=str(path)))


def test_an_unreadable_tokens_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=f"tokens file {tmp_path} cannot be read"):
        TokenStore.from_config(ApiConfig(tokens_file=str(tmp_path)))  # a directory


def test_a_tokens_file_that_is_not_utf8_is_named(tmp_path: Path) -> None:
    path = tmp_path / "tokens.toml"
    path.write_bytes(b'[[tokens]]\nname = "\xff"\n')
    with pytest.raises(ConfigError, match=f"tokens file {path} cannot be read"):
        TokenStore.from_config(ApiConfig(tokens_file=str(path)))


def test_a_tokens_file_that_is_not_toml_is_named_without_its_content(tmp_path: Path) -> None:
    path = write(tmp_path, f'[[tokens]]\nname = "ann"\ntoken = {ANN}\n')
    with pytest.raises(ConfigError, match=f"tokens file {path} is not valid TOML") as caught:
        TokenStore.from_config(ApiConfig(tokens_file=str(path)))
    assert ANN not in str(caught.value)


@pytest.mark.parametrize(
    ("entries", "expected"),
    [
        (
            [("ann", "operator", ANN), ("bob", "admin", BOB)],
            "tokens[1].role: Input should be 'viewer', 'operator' or 'system'",
        ),
        ([("ann", "operator", "short")], "tokens[0].token: String should have at least 16"),
        ([("", "operator", ANN)], "tokens[0].name: String should have at least 1"),
    ],
)
def test_a_bad_token_entry_names_its_field_and_never_its_secret(
    tmp_path: Path, entries: list[tuple[str, str, str]], expected: str
) -> None:
    text = "".join(
        f'[[tokens]]\nname = "{n}"\nrole = "{r}"\ntoken = "{t}"\n' for n, r, t in entries
    )
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as caught:
        TokenStore.from_config(ApiConfig(tokens_file=str(path)))
    message = str(caught.value)
    assert message.startswith(f"tokens file {path}: ")
    assert expected in message
    assert all(secret not in message for _, _, secret in entries)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("", "tokens: Field required"),
        ('tokens = "x"', "tokens: Input should be a valid list"),
        (f'[[tokens]]\nname = "ann"\ntoken = "{ANN}"\n', "tokens[0].role: Field required"),
        (
            f'[[tokens]]\nname = "ann"\nrole = "viewer"\ntoken = "{ANN}"\nlevel = 3\n',
            "tokens[0].level: Extra inputs are not permitted",
        ),
        (f'tokens = []\nsecret = "{ANN}"\n', "secret: Extra inputs are not permitted"),
        ('[[tokens]]\nname = "ann"\nrole = "viewer"\ntoken = 12\n', "tokens[0].token: Input"),
    ],
)
def test_a_malformed_tokens_file_names_the_field(tmp_path: Path, text: str, expected: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as caught:
        TokenStore.from_config(ApiConfig(tokens_file=str(path)))
    assert expected in str(caught.value)
    assert str(path) in str(caught.value)
    assert ANN not in str(caught.value)


@pytest.mark.parametrize(
    ("header", "expected"),
    [
        ("Bearer abc", "abc"),
        ("bearer abc", "abc"),
        ("BEARER abc", "abc"),
        ("  Bearer   abc  ", "abc"),
        ("Bearer\tabc", "abc"),
        (None, None),
        ("", None),
        ("Bearer", None),
        ("Bearer ", None),
        ("Bearer a b", None),
        ("Basic abc", None),
        ("Bearerabc", None),
        ("abc", None),
        ("Token abc", None),
    ],
)
def test_bearer_token(header: str | None, expected: str | None) -> None:
    assert bearer_token(header) == expected


@given(st.from_regex(r"[A-Za-z0-9_\-.~+/]+=*", fullmatch=True))
def test_bearer_token_returns_any_token_intact(secret: str) -> None:
    assert bearer_token(f"Bearer {secret}") == secret


def test_websocket_token_from_the_header() -> None:
    assert websocket_credentials(f"Bearer {ANN}", []) == (ANN, None)
    assert websocket_credentials(f"Bearer {ANN}", [SUBPROTOCOL]) == (ANN, SUBPROTOCOL)


def test_websocket_header_wins_over_the_subprotocol() -> None:
    assert websocket_credentials(f"Bearer {ANN}", [f"bearer.{BOB}"]) == (ANN, None)


def test_websocket_token_from_a_subprotocol_is_never_accepted_back() -> None:
    got = websocket_credentials(None, [SUBPROTOCOL, f"bearer.{ANN}"])
    assert got == (ANN, SUBPROTOCOL)
    got = websocket_credentials(None, [f"bearer.{ANN}"])
    assert got == (ANN, None)


def test_websocket_falls_back_to_the_subprotocol_when_the_header_is_not_bearer() -> None:
    assert websocket_credentials("Basic xyz", [f" bearer.{ANN} ", SUBPROTOCOL]) == (
        ANN,
        SUBPROTOCOL,
    )


@pytest.mark.parametrize("offered", [[], ["bearer."], ["Bearer.abc"], ["chat", "uw3hil.v2"]])
def test_websocket_without_credentials(offered: list[str]) -> None:
    token, accepted = websocket_credentials(None, offered)
    assert token is None
    assert accepted is None


OWN = own_origins("127.0.0.1", 8080)


@pytest.mark.parametrize(
    ("origin", "allowed", "expected"),
    [
        (None, OWN, True),
        (None, [], True),
        ("http://127.0.0.1:8080", OWN, True),
        ("https://127.0.0.1:8080", OWN, True),
        ("HTTP://LocalHost:8080/", OWN, True),
        ("http://127.0.0.1:8081", OWN, False),
        ("http://127.0.0.1", OWN, False),
        ("ws://127.0.0.1:8080", OWN, False),
        ("ftp://127.0.0.1:8080", OWN, False),
        ("http://evil.example", OWN, False),
        ("http://127.0.0.1:8080.evil.example", OWN, False),
        ("null", OWN, False),
        ("null", ["null"], False),
        ("", OWN, False),
        ("http://127.0.0.1:8080", [], False),
        ("https://ship.example", ["https://ship.example"], True),
        ("https://ship.example", ["HTTPS://SHIP.EXAMPLE/"], True),
        ("http://ship.example", ["https://ship.example"], False),
        ("https://ship.example:8443", ["https://ship.example"], False),
    ],
)
def test_origin_allowed(origin: str | None, allowed: list[str], expected: bool) -> None:
    assert origin_allowed(origin, allowed) is expected


@pytest.mark.parametrize(
    ("host", "port", "expected"),
    [
        ("127.0.0.1", 8080, {"127.0.0.1:8080", "localhost:8080"}),
        ("localhost", 80, {"localhost:80", "127.0.0.1:80"}),
        ("::1", 8080, {"[::1]:8080", "localhost:8080"}),
        ("10.0.0.5", 8443, {"10.0.0.5:8443"}),
        ("0.0.0.0", 8080, set()),
        ("::", 8080, set()),
    ],
)
def test_own_origins_come_from_the_bound_address_only(
    host: str, port: int, expected: set[str]
) -> None:
    origins = own_origins(host, port)
    assert {o.split("://", 1)[1] for o in origins} == expected
    assert {o.split("://", 1)[0] for o in origins} <= {"http", "https"}


def test_generate_tokens_are_fresh_valid_and_distinct() -> None:
    first, second = generate_tokens(), generate_tokens()
    assert [(t.name, t.role) for t in first] == [
        ("operator", "operator"),
        ("co-operator", "operator"),
        ("viewer", "viewer"),
        ("system", "system"),
    ]
    secrets = [t.token for t in first + second]
    assert len(set(secrets)) == len(secrets)
    for t in first:
        assert ApiToken.model_validate(t.model_dump()) == t
        assert len(t.token) >= 32
    store = TokenStore(first)  # would raise on a duplicate
    assert store.lookup(first[0].token) == Principal("operator", Role.OPERATOR)


def test_generated_tokens_fit_in_a_subprotocol() -> None:
    for t in generate_tokens():
        assert websocket_credentials(None, [f"bearer.{t.token}"])[0] == t.token


def test_api_token_itself_refuses_a_bad_role() -> None:
    with pytest.raises(ValidationError):
        ApiToken(name="x", role="admin", token=ANN)


def test_lookup_compares_every_entry(monkeypatch: pytest.MonkeyPatch, store: TokenStore) -> None:
    compared: list[bytes] = []
    real = security.hmac.compare_digest

    def counting(a: bytes, b: bytes) -> bool:
        compared.append(b)
        return real(a, b)

    monkeypatch.setattr(security.hmac, "compare_digest", counting)
    assert store.lookup(ANN) == Principal("ann", Role.OPERATOR)  # the first entry
    # Digests are compared, never the secrets themselves: one per entry, in order.
    assert compared == [hashlib.sha256(t.encode()).digest() for t in (ANN, BOB, VIC)]
