"""A server that lies: absurd usage, bodies nested a million deep, keys echoed back.

What a server reports is checked before it is kept (issue 28): each usage count is a whole
number from 0 to MAX_CALL_TOKENS or it is clamped with a note and the cost is unknown; a
body Python cannot parse is a retried fault and then one sentence; the key and the URL's
credentials never reach a reply, an error or a log line.
"""

from __future__ import annotations

import asyncio
import json
import logging

import pytest
from tests.chat_server import ChatServer, Fault

from agrivln._limits import MAX_CALL_TOKENS
from agrivln.models import (
    Message,
    ModelRequestError,
    ModelSettings,
    ModelUnavailableError,
    load_model,
)

KEY = "sk-test-0123456789abcdef"


def _body(usage: object, text: str = "<action>[FORWARD]</action>") -> bytes:
    message = {"role": "assistant", "content": text}
    choice = {"index": 0, "message": message, "finish_reason": "stop"}
    return json.dumps({"id": "x", "choices": [choice], "usage": usage}).encode()


def _model(url: str, **settings):
    s = ModelSettings(
        base_url=url,
        api_key=KEY,
        use_cache=False,
        max_retries=1,
        backoff_base_s=0.01,
        backoff_max_s=0.02,
        **settings,
    )
    return load_model("openai:gpt-4.1-mini", s)


def _ask(model):
    return asyncio.run(model.chat([Message("user", "go")]))


@pytest.mark.parametrize(
    ("usage", "kept", "in_note"),
    [
        ({"prompt_tokens": -5, "completion_tokens": 1e308}, (0, MAX_CALL_TOKENS), "1e+308"),
        ({"prompt_tokens": 12, "completion_tokens": 10**400}, (12, MAX_CALL_TOKENS), "1000"),
        ({"prompt_tokens": "12", "completion_tokens": 3}, (0, 3), "'12', not a number"),
        ({"prompt_tokens": 2.5, "completion_tokens": 3}, (2, 3), "2.5"),
        ({"prompt_tokens": MAX_CALL_TOKENS + 1, "completion_tokens": 3}, (MAX_CALL_TOKENS, 3), ""),
        ({"prompt_tokens": True, "completion_tokens": [1]}, (0, 0), "not a number"),
    ],
)
def test_absurd_usage_is_clamped_with_a_note_and_an_unknown_cost(
    usage, kept, in_note, tmp_path
):
    prices = tmp_path / "prices.json"
    prices.write_text('{"models": {"openai:gpt-4.1-mini": {"input": 0.4, "output": 1.6}}}')
    with ChatServer() as server:
        # json.dumps writes 10**400 as its digits: a whole number past any counter.
        server.push(Fault.raw(_body(usage)))
        reply = _ask(_model(server.url, price_file=prices))
    assert (reply.usage.input_tokens, reply.usage.output_tokens) == kept
    assert reply.usage.cost_usd is None
    assert reply.notes and all("not a" in n for n in reply.notes)
    assert in_note in " ".join(reply.notes)
    assert reply.text == "<action>[FORWARD]</action>"


def test_nan_and_infinite_usage_count_nothing():
    """NaN and Infinity (which Python's JSON reads) are no counts: 0 each, noted."""
    raw = _body({}).replace(b'"usage": {}', b'"usage": {"prompt_tokens": NaN, "completion_tokens": Infinity}')
    with ChatServer() as server:
        server.push(Fault.raw(raw))
        reply = _ask(_model(server.url))
    assert (reply.usage.input_tokens, reply.usage.output_tokens) == (0, 0)
    assert len(reply.notes) == 2 and reply.usage.cost_usd is None


def test_honest_usage_has_no_note_and_a_cost(tmp_path):
    # A local server is billed only through an explicit "openai:<model>" price.
    prices = tmp_path / "prices.json"
    prices.write_text('{"models": {"openai:gpt-4.1-mini": {"input": 0.4, "output": 1.6}}}')
    with ChatServer() as server:
        server.push(Fault.raw(_body({"prompt_tokens": 1000, "completion_tokens": 10})))
        reply = _ask(_model(server.url, price_file=prices))
    assert reply.notes == ()
    assert (reply.usage.input_tokens, reply.usage.output_tokens) == (1000, 10)
    assert reply.usage.cost_usd is not None and reply.usage.cost_usd > 0


def test_a_body_nested_a_million_deep_is_a_sentence_not_a_recursion_error():
    deep = b'{"choices": ' + b"[" * 1_000_000 + b"]" * 1_000_000 + b"}"
    with ChatServer() as server:
        server.responder = lambda _r: Fault.raw(deep)
        with pytest.raises(ModelUnavailableError) as caught:
            _ask(_model(server.url))
        assert server.request_count == 2  # the one retry, then the sentence
    message = str(caught.value)
    assert "nests deeper than Python can read" in message
    assert "RecursionError" not in message


def test_a_key_echoed_in_a_reply_or_an_error_is_scrubbed(caplog):
    url_key = "url-secret-9876"
    with ChatServer() as server:
        server.push(f"<action>[STOP]</action> your key is {KEY}")
        server.push(Fault.status(503, f"bad key {KEY} and {url_key}"))
        server.push(Fault.status(400, f"key {KEY} rejected for {url_key}"))
        model = _model(f"http://user:{url_key}@127.0.0.1:{server.port}/v1?api-key={url_key}")
        with caplog.at_level(logging.DEBUG):
            reply = _ask(model)
            with pytest.raises(ModelRequestError) as caught:
                _ask(model)
        sent = server.requests[0]
    assert KEY not in reply.text and "***" in reply.text
    message = str(caught.value)
    assert KEY not in message and url_key not in message and "***" in message
    assert KEY not in caplog.text and url_key not in caplog.text
    assert url_key not in repr(model) and url_key not in model.base_url
    assert all(url_key not in u for u in model.base_urls)
    # The query still goes to the server (Azure's api-version, a proxy's key): redaction is
    # of what is written and shown, not of what is sent.
    assert sent.path == f"/v1/chat/completions?api-key={url_key}"
