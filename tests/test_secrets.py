"""Credentials in URLs redacted, texts scrubbed of keys (issue 28, item 4)."""

from __future__ import annotations

import pytest

from agrivln._secrets import redact_url, scrub, url_secrets


@pytest.mark.parametrize(
    ("url", "shown"),
    [
        ("http://user:KEY1@host/v1?api-key=KEY2", "http://***@host/v1?api-key=***"),
        ("https://tok@h:8443/v1", "https://***@h:8443/v1"),
        (
            "https://h/v1?api-version=2024-06&access_token=abc&sig=xyz&Code=q",
            "https://h/v1?api-version=2024-06&access_token=***&sig=***&Code=***",
        ),
        ("http://h/v1?API%2DKEY=s3cret", "http://h/v1?API%2DKEY=***"),
        ("http://localhost:8000/v1", "http://localhost:8000/v1"),
        ("http://h/v1?model=x&page=2", "http://h/v1?model=x&page=2"),
        ("not a url", "not a url"),
        ("http://[::1/v1", "http://[::1/v1"),  # unparseable: left as it is, no traceback
    ],
)
def test_redact_url(url, shown):
    assert redact_url(url) == shown


def test_url_secrets_and_scrub():
    url = "http://alice:p%40ss-word@h/v1?api-key=KEY-123456&api-version=2024"
    found = url_secrets(url)
    assert {"alice", "p%40ss-word", "p@ss-word", "KEY-123456"} <= set(found)
    assert "2024" not in found
    text = "denied for alice with p@ss-word and KEY-123456 (KEY-123456)"
    assert scrub(text, found) == "denied for *** with *** and *** (***)"
    # A key holding another one is hidden whole; short values are not blanked out.
    assert scrub("sk-abcdef-long", ["sk-abcdef", "sk-abcdef-long", "ab"]) == "***"
