"""The response cache: key coverage, replay at zero cost, what is never stored, corruption, processes."""

from __future__ import annotations

import asyncio
import dataclasses
import io
import json
import multiprocessing
import os
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from agrivln.models import (
    ChatReply,
    GenerationConfig,
    Message,
    ModelSettings,
    ModelUnavailableError,
    ResponseCache,
    Usage,
    load_model,
)
from agrivln.models._cache import cache_key, shared_cache
from chat_server import Fault, Reply


def png(seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    buf = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, (24, 32, 3), dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


BASE = dict(
    kind="openai",
    base_url="http://127.0.0.1:1/v1",
    model="gpt-4.1-mini",
    config=GenerationConfig(),
    messages=[Message("system", "rules"), Message("user", "go", (png(0), png(1)))],
    extra={"image_max_side_px": 1024},
)


def variants():
    img = bytearray(png(1))
    img[len(img) // 2] ^= 1
    msgs = BASE["messages"]
    yield "kind", {"kind": "vllm"}
    yield "base_url", {"base_url": "http://127.0.0.1:2/v1"}
    yield "model", {"model": "gpt-4.1"}
    for name, value in [
        ("temperature", 0.7),
        ("max_tokens", 10),
        ("top_p", 0.5),
        ("seed", 1),
        ("stop", ("x",)),
    ]:
        yield name, {"config": dataclasses.replace(GenerationConfig(), **{name: value})}
    yield "system text", {"messages": [Message("system", "rules!"), msgs[1]]}
    yield "user text", {"messages": [msgs[0], Message("user", "go ", msgs[1].images)]}
    yield "role", {"messages": [Message("user", "rules"), msgs[1]]}
    yield "image byte", {"messages": [msgs[0], Message("user", "go", (png(0), bytes(img)))]}
    yield "image order", {"messages": [msgs[0], Message("user", "go", (png(1), png(0)))]}
    yield "image dropped", {"messages": [msgs[0], Message("user", "go", (png(0),))]}
    yield "extra message", {"messages": [*msgs, Message("assistant", "")]}
    yield "image size cap", {"extra": {"image_max_side_px": 512}}


def test_key_of_array_and_pil_images_covers_shape_and_pixels():
    def key(image):
        return cache_key(**{**BASE, "messages": [Message("user", "go", (image,))]})

    flat = np.zeros((4, 6, 3), np.uint8)
    assert key(flat) == key(flat.copy())
    assert key(flat) != key(flat.reshape(6, 4, 3))  # same bytes, other shape
    changed = flat.copy()
    changed[0, 0, 0] = 1
    assert key(flat) != key(changed)
    assert key(Image.fromarray(flat)) != key(Image.fromarray(changed))
    assert key(Image.fromarray(flat)) != key(flat)


def test_key_changes_with_every_input():
    base = cache_key(**BASE)
    assert base == cache_key(**BASE)
    seen = {base}
    for name, change in variants():
        key = cache_key(**{**BASE, **change})
        assert key not in seen, name
        seen.add(key)


def settings(server, tmp_path, **kw) -> ModelSettings:
    return ModelSettings(
        base_url=server.url,
        api_key="sk-test",
        cache_path=tmp_path / "cache.sqlite",
        backoff_base_s=0.005,
        **kw,
    )


def test_replay_makes_no_request_and_costs_nothing(chat_server, tmp_path):
    chat_server.responder = lambda req: Reply(
        f"answer to {req.text}", prompt_tokens=1000, completion_tokens=100
    )
    work = [[Message("user", f"q{i}", (png(i),))] for i in range(5)]
    # A local server is billed only through an explicit "openai:<model>" price.
    prices = tmp_path / "prices.json"
    prices.write_text('{"models": {"openai:gpt-4.1-mini": {"input": 0.4, "output": 1.6}}}')
    s = dataclasses.replace(settings(chat_server, tmp_path), price_file=prices)

    async def run(model):
        return await asyncio.gather(*(model.chat(m) for m in work))

    first = asyncio.run(run(load_model("openai:gpt-4.1-mini", s)))
    assert chat_server.request_count == 5
    assert all(not r.cached and r.usage.cost_usd > 0 for r in first)
    second = asyncio.run(run(load_model("openai:gpt-4.1-mini", s)))
    assert chat_server.request_count == 5
    assert [r.text for r in second] == [r.text for r in first]
    total = sum((r.usage for r in second), Usage(calls=0))
    assert total.cost_usd == 0.0 and total.cache_hits == 5 and total.calls == 5
    assert all(r.cached and r.attempts == 0 for r in second)
    assert total.input_tokens == 5000  # the original call's tokens are kept for the record


def test_different_setting_misses(chat_server, tmp_path):
    model = load_model("vllm:m", settings(chat_server, tmp_path))
    msgs = [Message("user", "q")]
    asyncio.run(model.chat(msgs))
    asyncio.run(model.chat(msgs, config=GenerationConfig(temperature=0.5)))
    asyncio.run(model.chat(msgs))
    assert chat_server.request_count == 2


def test_a_different_image_size_cap_is_asked_again_the_same_one_is_not(chat_server, tmp_path):
    """The image size cap decides what the server sees (a 640x360 frame sent at 640 or cut to
    256 px): one run with --image-max-side 256 after another with 1024 on the same cache asks
    the server again and gets its own answer; a third with 256 again is a hit."""
    frame = io.BytesIO()
    Image.fromarray(np.full((360, 640, 3), 90, dtype=np.uint8)).save(frame, format="JPEG")
    msgs = [Message("user", "where now?", (frame.getvalue(),))]
    chat_server.responder = lambda req: f"answer {chat_server.request_count}"

    def ask(cap: int) -> ChatReply:
        s = dataclasses.replace(settings(chat_server, tmp_path), image_max_side_px=cap)
        return asyncio.run(load_model("vllm:m", s).chat(msgs))

    wide, narrow, again = ask(1024), ask(256), ask(256)
    assert chat_server.request_count == 2
    assert not wide.cached and not narrow.cached and again.cached
    assert narrow.text != wide.text and again.text == narrow.text
    sizes = [Image.open(io.BytesIO(_decoded(r.image_urls[0]))).size for r in chat_server.requests]
    assert sizes == [(640, 360), (256, 144)]


def _decoded(data_url: str) -> bytes:
    import base64

    return base64.b64decode(data_url.split(",", 1)[1])


def test_length_and_empty_and_errors_are_never_cached(chat_server, tmp_path):
    model = load_model("vllm:m", settings(chat_server, tmp_path, max_retries=0))
    msgs = [Message("user", "q")]
    chat_server.push(Fault.length("[FOR"), Fault.length("[FOR"))
    assert asyncio.run(model.chat(msgs)).finish_reason == "length"
    assert asyncio.run(model.chat(msgs)).finish_reason == "length"
    assert chat_server.request_count == 2
    chat_server.push(Fault.status(500))
    with pytest.raises(ModelUnavailableError):
        asyncio.run(model.chat(msgs))
    assert asyncio.run(model.chat(msgs)).text == "[FORWARD]"
    assert chat_server.request_count == 4
    cache = ResponseCache(tmp_path / "other.sqlite")
    assert not cache.put_sync("k", ChatReply(text="  "))
    assert not cache.put_sync("k", ChatReply(text="x", finish_reason="length"))
    assert cache.put_sync("k", ChatReply(text="x"))
    assert len(cache) == 1


def test_corrupt_file_is_a_warning_and_a_miss(chat_server, tmp_path):
    path = tmp_path / "cache.sqlite"
    path.write_bytes(b"this is not a database, just garbage " * 100)
    model = load_model("vllm:m", settings(chat_server, tmp_path))
    with pytest.warns(RuntimeWarning, match="continuing without the cache"):
        reply = asyncio.run(model.chat([Message("user", "q")]))
    assert reply.text == "[FORWARD]" and not reply.cached
    asyncio.run(model.chat([Message("user", "q")]))
    assert chat_server.request_count == 2


def test_damaged_pages_are_a_warning_not_a_crash(tmp_path):
    path = tmp_path / "c.sqlite"
    cache = ResponseCache(path)
    for i in range(200):
        cache.put_sync(f"k{i}", ChatReply(text="x" * 500))
    cache.close()
    for suffix in ("-wal", "-shm"):
        (tmp_path / f"c.sqlite{suffix}").unlink(missing_ok=True)
    data = bytearray(path.read_bytes())
    data[4096 : len(data) - 4096] = b"\xff" * (len(data) - 8192)
    path.write_bytes(bytes(data))
    cache = ResponseCache(path)
    with pytest.warns(RuntimeWarning):
        results = [cache.get_sync(f"k{i}") for i in range(200)]
        cache.put_sync("new", ChatReply(text="y"))
    assert all(r is None or r.text == "x" * 500 for r in results)


def test_corrupt_entry_is_a_warning_and_a_miss(tmp_path):
    path = tmp_path / "c.sqlite"
    cache = ResponseCache(path)
    assert cache.put_sync("good", ChatReply(text="fine"))
    cache.close()
    with sqlite3.connect(path) as conn:
        conn.execute("INSERT INTO responses VALUES ('bad', '{\"text\": ', 0)")
        conn.execute("INSERT INTO responses VALUES ('wrong', '{\"text\": 42}', 0)")
        conn.execute("INSERT INTO responses VALUES ('list', '[1, 2]', 0)")
        conn.execute("INSERT INTO responses VALUES ('empty', '{\"text\": \"  \"}', 0)")
        conn.execute(
            "INSERT INTO responses VALUES ('cut', "
            '\'{"text": "part", "finish_reason": "length"}\', 0)'
        )
        conn.execute(
            "INSERT INTO responses VALUES ('tokens', "
            '\'{"text": "x", "usage": {"input_tokens": "many"}}\', 0)'
        )
        # Counts no backend stores (they are clamped when the server reports them).
        for name, count in (("huge", "1e308"), ("negative", "-5"), ("digits", "1" + "0" * 30)):
            conn.execute(
                f"INSERT INTO responses VALUES ('{name}', "
                f'\'{{"text": "x", "usage": {{"output_tokens": {count}}}}}\', 0)'
            )
        conn.execute("INSERT INTO responses VALUES ('deep', ?, 0)", ("[" * 100_000 + "]" * 100_000,))
    cache = ResponseCache(path)
    assert cache.get_sync("good").text == "fine"
    for key in ("bad", "wrong", "list", "empty", "cut", "tokens", "huge", "negative", "digits", "deep"):
        with pytest.warns(RuntimeWarning, match="corrupt"):
            assert cache.get_sync(key) is None
    assert cache.put_sync("bad", ChatReply(text="repaired"))
    assert cache.get_sync("bad").text == "repaired"


def test_unwritable_location_is_a_warning(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    cache = ResponseCache(blocker / "sub" / "c.sqlite")
    with pytest.warns(RuntimeWarning):
        assert cache.get_sync("k") is None
    assert not cache.put_sync("k", ChatReply(text="x"))


@pytest.mark.parametrize("where", ["/dev/null", "fifo", "folder", "dangling"])
def test_a_cache_lives_only_in_a_regular_file(tmp_path, where):
    """``--cache /dev/null`` made /dev/null-journal; a FIFO, a folder or a dangling link is
    no cache file either: one warning, no file made beside it, the run goes on uncached."""
    if where == "/dev/null":
        path = Path("/dev/null")
    else:
        path = tmp_path / "c.sqlite"
        if where == "fifo":
            os.mkfifo(path)
        elif where == "folder":
            path.mkdir()
        else:
            path.symlink_to(tmp_path / "gone" / "c.sqlite")
    before = set(os.listdir(path.parent))
    cache = ResponseCache(path)
    with pytest.warns(RuntimeWarning, match="not a regular file"):
        assert cache.get_sync("k") is None
    assert not cache.put_sync("k", ChatReply(text="x"))
    assert set(os.listdir(path.parent)) == before
    assert not Path("/dev/null-journal").exists() or where != "/dev/null"


def _writer(path: str, worker: int, n: int, queue) -> None:
    cache = shared_cache(path)  # the parent's object, inherited through fork
    errors = 0
    for i in range(n):
        key = f"key{i}"
        try:
            cache.put_sync(key, ChatReply(text=f"w{worker}-{i}", usage=Usage(input_tokens=i)))
            got = cache.get_sync(key)
            if got is None or not got.text.endswith(f"-{i}"):
                errors += 1
        except Exception:
            errors += 1
    queue.put(errors)


def test_two_processes_write_the_same_keys(tmp_path):
    path = str(tmp_path / "shared.sqlite")
    shared_cache(path).put_sync("parent", ChatReply(text="opened before the fork"))
    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    procs = [ctx.Process(target=_writer, args=(path, w, 150, queue)) for w in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(30)
    assert [p.exitcode for p in procs] == [0, 0]
    assert [queue.get(timeout=5), queue.get(timeout=5)] == [0, 0]
    cache = ResponseCache(path)
    assert len(cache) == 151
    for i in range(150):
        assert cache.get_sync(f"key{i}").text in {f"w0-{i}", f"w1-{i}"}
    with sqlite3.connect(path) as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        value = conn.execute("SELECT value FROM responses LIMIT 1").fetchone()[0]
    assert json.loads(value)["usage"]["input_tokens"] >= 0  # JSON values, no pickle


def test_many_tasks_share_one_cache(tmp_path):
    cache = ResponseCache(tmp_path / "c.sqlite")

    async def run():
        await asyncio.gather(*(cache.put(f"k{i}", ChatReply(text=str(i))) for i in range(40)))
        return await asyncio.gather(*(cache.get(f"k{i}") for i in range(40)))

    replies = asyncio.run(run())
    assert [r.text for r in replies] == [str(i) for i in range(40)]
