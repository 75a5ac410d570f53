"""Spec strings, environment variables, configuration errors, prices, usage and images."""

from __future__ import annotations

import asyncio
import base64
import io
import json
import sys

import numpy as np
import pytest
from PIL import Image

from agrivln.models import (
    NO_USAGE,
    ChatModel,
    Message,
    ModelConfigError,
    ModelSettings,
    encode_image_jpeg,
    load_model,
    load_price_table,
    to_data_url,
)
from agrivln.models._prices import builtin_price_table
from chat_server import Reply

ENV_VARS = [
    "OPENAI_API_KEY", "OPENAI_BASE_URL", "OLLAMA_HOST", "VLLM_BASE_URL", "VLLM_API_KEY",
    "OPENROUTER_API_KEY", "GEMINI_API_KEY", "GOOGLE_API_KEY", "AGRIVLN_CACHE",
]  # fmt: skip


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    for name in ENV_VARS:
        monkeypatch.delenv(name, raising=False)


NOCACHE = ModelSettings(use_cache=False)


def _importable(name: str) -> bool:
    """Whether ``name`` can be imported (``None`` in ``sys.modules`` counts as absent)."""
    import importlib.util

    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


needs_torch = pytest.mark.skipif(
    not (_importable("torch") and _importable("transformers")),
    reason="needs the hf extra (torch and transformers): pip install 'agrivln[hf]'",
)


def test_unknown_prefix_lists_the_valid_ones():
    with pytest.raises(ModelConfigError) as info:
        load_model("claude:opus")
    for prefix in ("openai:", "ollama:", "vllm:", "openrouter:", "gemini:", "hf:"):
        assert prefix in str(info.value)
    with pytest.raises(ModelConfigError, match="names no model"):
        load_model("openai:")


@pytest.mark.parametrize(
    ("spec", "env"),
    [
        ("openai:gpt-4.1-mini", "OPENAI_API_KEY"),
        ("openrouter:meta-llama/llama-4-maverick", "OPENROUTER_API_KEY"),
        ("gemini:gemini-2.5-flash", "GEMINI_API_KEY"),
    ],
)
def test_missing_key_names_the_variable(spec, env):
    with pytest.raises(ModelConfigError, match=f"set {env}"):
        load_model(spec, NOCACHE)


def test_keys_and_urls_from_the_environment(monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-1")
    m = load_model("openai:gpt-4.1-mini", NOCACHE)
    assert m.base_url == "https://api.openai.com/v1" and m.name == "openai:gpt-4.1-mini"
    monkeypatch.setenv("OPENAI_BASE_URL", "http://lmstudio:1234/v1")
    assert load_model("openai:x", NOCACHE).base_url == "http://lmstudio:1234/v1"
    monkeypatch.delenv("OPENAI_API_KEY")
    assert (
        load_model("openai:x", NOCACHE).base_url == "http://lmstudio:1234/v1"
    )  # self-hosted: no key needed
    monkeypatch.setenv("GOOGLE_API_KEY", "g")
    assert load_model("gemini:gemini-2.5-flash", NOCACHE).key_env == "GOOGLE_API_KEY"


def test_ollama_host_forms(monkeypatch):
    assert load_model("ollama:qwen2.5vl:7b", NOCACHE).base_url == "http://localhost:11434/v1"
    assert load_model("ollama:qwen2.5vl:7b", NOCACHE).model == "qwen2.5vl:7b"
    monkeypatch.setenv("OLLAMA_HOST", "0.0.0.0:11500")
    assert load_model("ollama:m", NOCACHE).base_url == "http://0.0.0.0:11500/v1"
    monkeypatch.setenv("OLLAMA_HOST", "gpu-box")
    assert load_model("ollama:m", NOCACHE).base_url == "http://gpu-box:11434/v1"
    monkeypatch.setenv("OLLAMA_HOST", "https://ollama.example.org/")
    assert load_model("ollama:m", NOCACHE).base_url == "https://ollama.example.org/v1"


def test_invalid_settings_are_named():
    with pytest.raises(
        ModelConfigError,
        match=r"max_in_flight must be >= 1.*request_timeout_s|request_timeout_s must be > 0.*max_in_flight",
    ):
        load_model("ollama:m", ModelSettings(use_cache=False, max_in_flight=0, request_timeout_s=0))


def test_vllm_needs_a_url(monkeypatch):
    with pytest.raises(ModelConfigError, match="--base-url URL or set VLLM_BASE_URL"):
        load_model("vllm:Qwen/Qwen2.5-VL-7B-Instruct", NOCACHE)
    monkeypatch.setenv("VLLM_BASE_URL", "http://gpu-box:8000")
    assert load_model("vllm:q", NOCACHE).base_url == "http://gpu-box:8000/v1"
    s = ModelSettings(use_cache=False, base_url="http://other:9000/v1/")
    assert load_model("vllm:q", s).base_url == "http://other:9000/v1"


def test_missing_hf_extra_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(ModelConfigError, match=r"pip install 'agrivln\[hf\]'"):
        load_model("hf:some/repo", NOCACHE)


@needs_torch
@pytest.mark.parametrize("path", ["/no/such/model", "./missing-vlm", "~/nope/x", "a/b/c"])
def test_missing_hf_folder_is_named(path, tmp_path):
    with pytest.raises(ModelConfigError, match="no such folder"):
        load_model(f"hf:{path}", NOCACHE)


def test_cache_wrapper_by_default(tmp_path, monkeypatch):
    monkeypatch.setenv("AGRIVLN_CACHE", str(tmp_path / "c.sqlite"))
    m = load_model("ollama:m")
    assert isinstance(m, ChatModel)
    assert m.cache.path == (tmp_path / "c.sqlite").resolve()


def test_price_table_and_cost():
    table = builtin_price_table()
    assert table.as_of
    for name in ("gpt-4.1-mini", "gpt-4.1", "gpt-4o", "gpt-4o-mini", "gpt-5", "gpt-5-mini"):
        assert table.lookup("openai", name) is not None
    # 600 fresh input, 400 cached input, 200 output tokens of gpt-4.1-mini.
    assert table.cost_usd("openai", "gpt-4.1-mini", 1000, 200, 400) == pytest.approx(
        (600 * 0.40 + 400 * 0.10 + 200 * 1.60) / 1e6
    )
    assert table.cost_usd("openai", "gpt-4.1-mini-2025-04-14", 1000, 0) == pytest.approx(0.0004)
    assert table.cost_usd("openai", "my-finetune", 1000, 200) is None
    assert (
        table.cost_usd("vllm", "gpt-4o", 1000, 200) is None
    )  # a local server is not billed by OpenAI
    assert table.cost_usd("ollama", "qwen2.5vl:7b", 10, 10) is None
    # openai: at another server than api.openai.com is not billed at OpenAI's prices.
    assert table.cost_usd("openai", "gpt-4.1-mini", 1000, 200, official=False) is None


def test_price_file_overrides(tmp_path):
    path = tmp_path / "prices.json"
    path.write_text(
        json.dumps(
            {
                "models": {
                    "ollama:qwen2.5vl:7b": {"input": 0, "output": 0},
                    "gpt-4.1-mini": {"input": 1, "output": 2},
                }
            }
        )
    )
    table = load_price_table(path)
    assert table.cost_usd("ollama", "qwen2.5vl:7b", 100, 100) == 0.0
    assert table.cost_usd("openai", "gpt-4.1-mini", 1_000_000, 0) == pytest.approx(1.0)
    assert table.lookup("openai", "gpt-4o") is not None
    path.write_text(json.dumps({"models": {"x": {"input": 1}}}))
    with pytest.raises(ModelConfigError, match="'x' needs 'input' and 'output'"):
        load_price_table(path)
    with pytest.raises(ModelConfigError, match="cannot read"):
        load_price_table(tmp_path / "missing.json")


def test_usage_accounting_end_to_end(chat_server, tmp_path):
    prices = tmp_path / "prices.json"
    prices.write_text(
        '{"models": {"openai:gpt-4.1-mini": {"input": 0.4, "cached_input": 0.1, "output": 1.6}}}'
    )
    chat_server.push(Reply("local", prompt_tokens=1000, completion_tokens=200))
    plain = ModelSettings(base_url=chat_server.url, api_key="k", use_cache=False)
    # A compatible server answering as gpt-4.1-mini is not OpenAI: cost unknown, not guessed.
    local = asyncio.run(load_model("openai:gpt-4.1-mini", plain).chat([Message("user", "w")]))
    assert local.usage.cost_usd is None
    chat_server.push(
        Reply(
            "a", prompt_tokens=1000, completion_tokens=200, cached_tokens=400, reasoning_tokens=50
        )
    )
    chat_server.push(Reply("b", prompt_tokens=10, completion_tokens=5))
    s = ModelSettings(base_url=chat_server.url, api_key="k", use_cache=False, price_file=prices)
    model = load_model("openai:gpt-4.1-mini", s)
    r1 = asyncio.run(model.chat([Message("user", "x")]))
    r2 = asyncio.run(model.chat([Message("user", "y")]))
    u = r1.usage
    assert (u.input_tokens, u.output_tokens, u.cached_tokens, u.reasoning_tokens) == (
        1000,
        200,
        400,
        50,
    )
    assert u.cost_usd == pytest.approx(6.0e-4)
    assert u.latency_s > 0 and u.calls == 1 and u.cache_hits == 0
    total = NO_USAGE + r1.usage + r2.usage
    assert total.calls == 2 and total.input_tokens == 1010
    assert total.cost_usd == pytest.approx(6.0e-4 + (10 * 0.4 + 5 * 1.6) / 1e6)
    unknown = load_model("vllm:local", s)
    chat_server.push(Reply("c"))
    assert asyncio.run(unknown.chat([Message("user", "z")])).usage.cost_usd is None


def _jpeg_size(data: bytes) -> tuple[int, int]:
    img = Image.open(io.BytesIO(data))
    assert img.format == "JPEG"
    return img.size


def test_encode_image_resizes_only_when_larger():
    small = np.full((48, 64, 3), 120, dtype=np.uint8)
    big = np.zeros((1000, 2000, 3), dtype=np.uint8)
    assert _jpeg_size(encode_image_jpeg(small, 512)) == (64, 48)
    assert _jpeg_size(encode_image_jpeg(big, 512)) == (512, 256)
    assert _jpeg_size(encode_image_jpeg(big, None)) == (2000, 1000)
    jpeg = encode_image_jpeg(small, 512)
    assert (
        encode_image_jpeg(jpeg, 512) is jpeg or encode_image_jpeg(jpeg, 512) == jpeg
    )  # no re-encoding
    buf = io.BytesIO()
    Image.fromarray(big).save(buf, format="PNG")
    assert _jpeg_size(encode_image_jpeg(buf.getvalue(), 1000)) == (1000, 500)
    url = to_data_url(jpeg)
    assert (
        url.startswith("data:image/jpeg;base64,") and base64.b64decode(url.split(",", 1)[1]) == jpeg
    )
    with pytest.raises(ValueError, match="cannot decode image"):
        encode_image_jpeg(b"not an image", 10)


def test_images_travel_as_data_urls(chat_server):
    buf = io.BytesIO()
    Image.fromarray(np.zeros((300, 900, 3), dtype=np.uint8)).save(buf, format="PNG")
    s = ModelSettings(base_url=chat_server.url, use_cache=False, image_max_side_px=450)
    model = load_model("vllm:m", s)
    asyncio.run(
        model.chat(
            [Message("system", "rules"), Message("user", "look", (buf.getvalue(), buf.getvalue()))]
        )
    )
    req = chat_server.requests[0]
    assert req.messages[0] == {"role": "system", "content": "rules"}
    content = req.messages[1]["content"]
    assert content[0] == {"type": "text", "text": "look"}
    assert len(req.image_urls) == 2
    data = base64.b64decode(req.image_urls[0].split(",", 1)[1])
    assert _jpeg_size(data) == (450, 150)


@pytest.mark.parametrize("cap", [64, 65, 0], ids=["at-the-cap", "below-it", "no-cap"])
def test_a_jpeg_within_the_cap_reaches_the_server_as_its_bytes(chat_server, cap):
    """A camera frame already small enough is sent as it is, never decoded: even one damaged
    past its frame header (which no decoder opens) reaches the server byte for byte, at
    exactly the size cap as below it."""
    buf = io.BytesIO()
    Image.fromarray(np.full((48, 64, 3), 90, dtype=np.uint8)).save(buf, format="JPEG")
    raw = buf.getvalue()
    sof = raw.index(b"\xff\xc0")
    frame = raw[: sof + 2 + int.from_bytes(raw[sof + 2 : sof + 4], "big")] + b"\xff\xda"
    with pytest.raises(Exception):  # noqa: B017 - any decoder error: the frame is damaged
        Image.open(io.BytesIO(frame)).load()
    s = ModelSettings(base_url=chat_server.url, use_cache=False, image_max_side_px=cap)
    asyncio.run(load_model("vllm:m", s).chat([Message("user", "look", (frame,))]))
    (url,) = chat_server.requests[0].image_urls
    assert base64.b64decode(url.split(",", 1)[1]) == frame


def test_openai_prices_apply_at_the_official_api_only(monkeypatch):
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    data = {
        "choices": [{"message": {"content": "ok"}, "finish_reason": "stop"}],
        "usage": {"prompt_tokens": 1000, "completion_tokens": 200},
    }
    hosted = load_model("openai:gpt-4.1-mini", ModelSettings(api_key="k", use_cache=False))
    assert hosted._reply(data, 0.1, 1).usage.cost_usd == pytest.approx(7.2e-4)
    no_usage = {"choices": data["choices"]}
    assert hosted._reply(no_usage, 0.1, 1).usage.cost_usd is None  # tokens unknown: cost too
    local = ModelSettings(api_key="k", use_cache=False, base_url="http://127.0.0.1:9/v1")
    assert load_model("openai:gpt-4.1-mini", local)._reply(data, 0.1, 1).usage.cost_usd is None


@needs_torch
def test_hf_cache_identity_changes_when_the_folder_is_saved_again(tmp_path):
    import os

    (tmp_path / "config.json").write_text("{}")
    model = load_model(f"hf:{tmp_path}", NOCACHE)  # nothing is loaded before the first call
    before = model.cache_identity()
    assert before == model.cache_identity()
    (tmp_path / "model.safetensors").write_bytes(b"new weights")
    os.utime(tmp_path / "config.json", ns=(1, 1))
    assert model.cache_identity() != before


def test_the_cache_env_path_expands_the_home_folder(tmp_path, monkeypatch):
    """``AGRIVLN_CACHE=~/...`` names a file under the home folder, never a folder called
    ``~`` in the current one."""
    from agrivln.models._settings import default_cache_path

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("AGRIVLN_CACHE", "~/agrivln/c.sqlite")
    assert default_cache_path() == tmp_path / "agrivln" / "c.sqlite"
