"""In-process transformers backend (``hf:<repo-or-local-path>``); torch loads lazily.

One model instance per path is shared by every [`HFModel`][] of the process. Calls run
in a worker thread, one at a time (an asyncio lock per event loop, and a thread lock under
it), so concurrent episodes never race on the weights or the random state.
"""

from __future__ import annotations

import asyncio
import io
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agrivln.models._errors import ModelConfigError, ModelRequestError
from agrivln.models._prices import PriceTable
from agrivln.models._settings import ModelSettings
from agrivln.models._types import ChatReply, GenerationConfig, Message, Usage

_EXTRA_HINT = "pip install 'agrivln[hf]'"
DEFAULT_MAX_NEW_TOKENS = 256


def _import_hf() -> tuple[Any, Any]:
    try:
        import torch
        import transformers
    except ImportError as exc:
        raise ModelConfigError(
            f"the hf: backend needs torch and transformers ({exc.name} is missing): {_EXTRA_HINT}"
        ) from exc
    return torch, transformers


def pick_device(torch: Any) -> str:
    """``cuda`` when available, then ``mps``, then ``cpu``."""
    if torch.cuda.is_available():
        return "cuda"
    mps = getattr(torch.backends, "mps", None)
    if mps is not None and mps.is_available():
        return "mps"
    return "cpu"


@dataclass
class _Loaded:
    processor: Any
    model: Any
    device: str
    takes_images: bool
    lock: threading.Lock


_loaded: dict[str, _Loaded] = {}
_loaded_lock = threading.Lock()


def _load(path: str) -> _Loaded:
    with _loaded_lock:
        if path in _loaded:
            return _loaded[path]
        torch, tf = _import_hf()
        device = pick_device(torch)
        # float32 on CPU (bf16 matmuls there are slow or missing); the checkpoint's dtype elsewhere.
        dtype: Any = (
            "auto" if device == "cuda" else (torch.float16 if device == "mps" else torch.float32)
        )
        try:
            processor = tf.AutoProcessor.from_pretrained(path)
        except Exception as exc:
            raise ModelConfigError(
                f"hf:{path}: cannot load its processor/tokenizer ({exc})"
            ) from exc
        model = None
        errors = []
        for cls_name in (
            "AutoModelForImageTextToText",
            "AutoModelForVision2Seq",
            "AutoModelForCausalLM",
        ):
            cls = getattr(tf, cls_name, None)
            if cls is None:
                continue
            try:
                model = cls.from_pretrained(path, dtype=dtype)
                break
            except (ValueError, KeyError, OSError) as exc:
                errors.append(f"{cls_name}: {exc}")
        if model is None:
            raise ModelConfigError(
                f"hf:{path}: no image-text or causal LM class fits it: {'; '.join(errors)}"
            )
        model.to(device)
        model.eval()
        takes_images = getattr(processor, "image_processor", None) is not None
        loaded = _Loaded(processor, model, device, takes_images, threading.Lock())
        _loaded[path] = loaded
        return loaded


def _looks_like_a_path(spec: str) -> bool:
    """Whether ``spec`` is meant as a local folder (a Hub repo id is ``name`` or ``owner/name``)."""
    return spec.startswith(("/", ".", "~")) or "\\" in spec or spec.count("/") > 1


class HFModel:
    """A transformers model run in this process.

    Args:
        path: A local folder or a Hub repo id (loaded on the first call).
        settings: Image size cap (other settings concern servers).
        prices: Price table (``hf:<path>`` keys; unknown otherwise).
    """

    def __init__(
        self, path: str, *, settings: ModelSettings | None = None, prices: PriceTable | None = None
    ) -> None:
        local = Path(path).expanduser()
        self.path = str(local.resolve()) if local.exists() else path
        self.name = f"hf:{path}"
        self.kind = "hf"
        self.model = path
        self.settings = settings or ModelSettings()
        self.prices = prices
        self._locks: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, asyncio.Lock] = (
            weakref.WeakKeyDictionary()
        )
        _import_hf()  # fail at load_model time, with the extra named
        if not local.exists() and _looks_like_a_path(path):
            raise ModelConfigError(
                f"hf:{path}: no such folder ({local.resolve()}); give an existing local model "
                "folder or a Hub repo id such as HuggingFaceTB/SmolVLM-256M-Instruct"
            )

    def __repr__(self) -> str:
        return f"HFModel({self.path!r})"

    def cache_identity(self) -> dict[str, Any]:
        """What, besides messages and settings, decides the reply (enters the cache key).

        For a local folder this includes the name, size and modification time of each of its
        files, so that a model saved again into the same folder is a cache miss.
        """
        extra: dict[str, Any] = {"image_max_side_px": self.settings.image_max_side_px}
        folder = Path(self.path)
        if folder.is_dir():
            extra["files"] = sorted(
                (f.name, st.st_size, st.st_mtime_ns)
                for f in folder.iterdir()
                if f.is_file() and (st := f.stat())
            )
        return {"kind": "hf", "base_url": self.path, "model": self.model, "extra": extra}

    def _lock(self) -> asyncio.Lock:
        loop = asyncio.get_running_loop()
        lock = self._locks.get(loop)
        if lock is None:
            lock = self._locks[loop] = asyncio.Lock()
        return lock

    async def chat(
        self, messages: list[Message], *, config: GenerationConfig | None = None
    ) -> ChatReply:
        """Generate a reply (greedy unless ``config.temperature`` > 0) in a worker thread."""
        config = config or GenerationConfig()
        async with self._lock():
            return await asyncio.to_thread(self._chat_sync, messages, config)

    def _chat_sync(self, messages: list[Message], config: GenerationConfig) -> ChatReply:
        start = time.monotonic()
        loaded = _load(self.path)
        with loaded.lock:
            try:
                reply = self._generate(loaded, messages, config)
            except ModelRequestError:
                raise
            except (RuntimeError, ValueError, IndexError, TypeError) as exc:
                # Context overflow, image/token mismatch, out of memory: not retryable here.
                raise ModelRequestError(f"{self.name}: generation failed: {exc}") from exc
        latency = time.monotonic() - start
        usage = Usage(
            input_tokens=reply[1],
            output_tokens=reply[2],
            latency_s=latency,
            cost_usd=self.prices.cost_usd("hf", self.model, reply[1], reply[2])
            if self.prices
            else None,
        )
        return ChatReply(
            text=reply[0], finish_reason=reply[3], usage=usage, latency_s=latency, model=self.model
        )

    def _generate(
        self, loaded: _Loaded, messages: list[Message], config: GenerationConfig
    ) -> tuple[str, int, int, str]:
        import torch
        from PIL import Image

        from agrivln.models._images import encode_image_jpeg

        images: list[Any] = []
        conversation: list[dict[str, Any]] = []
        for m in messages:
            if m.images and not loaded.takes_images:
                raise ModelRequestError(
                    f"{self.name} takes text only, but a {m.role} message has images"
                )
            if loaded.takes_images:
                content: Any = [{"type": "image"} for _ in m.images] + [
                    {"type": "text", "text": m.text}
                ]
                for raw in m.images:
                    jpeg = encode_image_jpeg(raw, self.settings.image_max_side_px)
                    images.append(Image.open(io.BytesIO(jpeg)).convert("RGB"))
            else:
                content = m.text
            conversation.append({"role": m.role, "content": content})
        proc = loaded.processor
        prompt = proc.apply_chat_template(conversation, add_generation_prompt=True, tokenize=False)
        if loaded.takes_images:
            inputs = proc(text=prompt, images=images or None, return_tensors="pt")
        else:
            inputs = proc(prompt, return_tensors="pt", add_special_tokens=False)
        inputs = inputs.to(loaded.device)
        tokenizer = getattr(proc, "tokenizer", proc)
        max_new = config.max_tokens or DEFAULT_MAX_NEW_TOKENS
        gen: dict[str, Any] = {"max_new_tokens": max_new}
        if config.temperature:
            gen.update(do_sample=True, temperature=config.temperature)
            if config.top_p is not None:
                gen["top_p"] = config.top_p
        else:
            gen["do_sample"] = False
        pad = (
            tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id
        )
        if pad is not None:
            gen["pad_token_id"] = pad
        if config.seed is not None:
            torch.manual_seed(config.seed)
        with torch.inference_mode():
            out = loaded.model.generate(**inputs, **gen)
        n_in = int(inputs["input_ids"].shape[1])
        new = out[0, n_in:]
        n_out = int(new.shape[0])
        text = tokenizer.decode(new, skip_special_tokens=True)
        eos = tokenizer.eos_token_id
        ended = n_out > 0 and eos is not None and int(new[-1]) == eos
        finish = "length" if n_out >= max_new and not ended else "stop"
        for s in config.stop:
            if s and s in text:
                text = text[: text.index(s)]
                finish = "stop"
        return text, n_in, n_out, finish


__all__ = ["HFModel", "pick_device"]
