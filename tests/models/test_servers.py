"""Several servers of one model (``--base-url`` given more than once)."""

from __future__ import annotations

import asyncio

from tests.chat_server import ChatServer, Fault

from agrivln.models import Message, ModelSettings, load_model


def _settings(first: str, *more: str) -> ModelSettings:
    return ModelSettings(
        base_url=first,
        more_base_urls=more,
        use_cache=False,
        max_in_flight=2,
        backoff_base_s=0.01,
        backoff_max_s=0.05,
    )


async def _calls(model, n: int) -> list[str]:
    async def one(i: int) -> str:
        reply = await model.chat([Message("user", f"step {i}")])
        return reply.text

    return await asyncio.gather(*(one(i) for i in range(n)))


def test_calls_spread_over_servers_each_with_its_own_bound():
    """Concurrent calls go to both servers, and neither has more than max_in_flight at once."""
    with ChatServer() as a, ChatServer() as b:
        a.delay_s = b.delay_s = 0.05
        model = load_model("vllm:tiny", _settings(a.url, b.url))
        texts = asyncio.run(_calls(model, 12))
    assert texts == ["[FORWARD]"] * 12
    assert a.request_count + b.request_count == 12
    assert a.request_count >= 4 and b.request_count >= 4
    assert a.max_in_flight <= 2 and b.max_in_flight <= 2


def test_a_failing_server_is_left_out_and_no_call_fails():
    """One server down (connection refused) and one answering 500s: every call is answered by
    the healthy server; once they failed, the next calls leave them out."""
    with ChatServer() as good, ChatServer() as flaky:
        dead = ChatServer().start()
        dead_url = dead.url
        dead.stop()  # nothing listens there any more
        flaky.responder = lambda _req: Fault.status(503)
        model = load_model("vllm:tiny", _settings(dead_url, flaky.url, good.url))
        texts = asyncio.run(_calls(model, 20))
        tried = flaky.request_count
        assert tried >= 1  # calls did go there at first
        texts += asyncio.run(_calls(model, 20))
    assert texts == ["[FORWARD]"] * 40
    assert good.request_count == 40
    assert flaky.request_count == tried  # left out after failing
    down = {s.url: s.failures for s in model.servers}
    assert down[good.url.rstrip("/")] == 0 and min(down.values()) == 0


def test_one_call_at_a_time_goes_round_the_servers():
    """A caller with one call in flight at a time (a Ray worker playing one episode) sees
    every server idle at every call: the ties go round, so each server gets its third."""
    with ChatServer() as a, ChatServer() as b, ChatServer() as c:
        model = load_model("vllm:tiny", _settings(a.url, b.url, c.url))

        async def one_by_one() -> None:
            for i in range(30):
                await model.chat([Message("user", f"step {i}")])

        asyncio.run(one_by_one())
        assert [s.request_count for s in (a, b, c)] == [10, 10, 10]


def test_a_server_that_answered_again_is_left_out_for_the_first_spell_after_its_next_fault():
    """A fault leaves a server out for 2 s (doubling while it keeps failing); an answer resets
    that. So a server that failed, answered again, then failed once more is back 2 s after its
    second fault, not 4 s: calls made 2.4 s after it reach that server again."""
    import time

    from agrivln.models._openai import SERVER_DOWN_FIRST_S

    with ChatServer() as first, ChatServer() as second:
        model = load_model("vllm:tiny", _settings(first.url, second.url))
        failing = [True]
        first.responder = lambda _req: Fault.status(503) if failing[0] else "[FORWARD]"

        def fail_once_there() -> None:
            """One call at a time until one reached ``first`` (ties go round the servers)."""
            before = first.request_count
            for _ in range(4):
                asyncio.run(_calls(model, 1))
                if first.request_count > before:
                    return
            raise AssertionError("no call reached the first server")

        def answered_by_first(calls: int) -> int:
            before = first.request_count
            assert asyncio.run(_calls(model, calls)) == ["[FORWARD]"] * calls
            return first.request_count - before

        fail_once_there()  # fault 1: left out 2 s
        failing[0] = False
        time.sleep(SERVER_DOWN_FIRST_S + 0.2)
        assert answered_by_first(4) >= 1  # back, and it answers: its spell is reset
        failing[0] = True
        fail_once_there()  # fault 2: out 2 s again, not 4
        failing[0] = False
        time.sleep(SERVER_DOWN_FIRST_S + 0.4)
        assert answered_by_first(4) >= 1


def test_with_servers_lists_each_base_url_once():
    """``--base-url`` given n times makes ``base_url`` the first and the other n - 1
    ``more_base_urls``: the first server is never listed twice, one gives no extra."""
    base = ModelSettings()
    three = base.with_servers(["http://a", "http://b", "http://c"])
    assert (three.base_url, three.more_base_urls) == ("http://a", ("http://b", "http://c"))
    one = base.with_servers(["http://a"])
    assert (one.base_url, one.more_base_urls) == ("http://a", ())
    none = base.with_servers([])
    assert (none.base_url, none.more_base_urls) == (None, ())
