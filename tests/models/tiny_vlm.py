"""Tiny randomly-initialised transformers models, built offline in a test (no download).

``build_tiny_vlm(folder)`` saves a LLaVA-style image-text model (2-layer CLIP vision tower,
2-layer Llama, hidden size 32) with a ``LlavaProcessor`` (``CLIPImageProcessor`` and a
byte-level BPE tokenizer trained here with ``tokenizers``) and a chat template; it loads
back with ``AutoProcessor`` + ``AutoModelForImageTextToText`` and so through
``load_model("hf:<folder>")``. ``build_tiny_llm(folder)`` saves a text-only 2-layer Llama
with its tokenizer (loaded through the ``AutoModelForCausalLM`` fallback). Both take a few
seconds on CPU; the output is random text, only its plumbing is real.
"""

from __future__ import annotations

from pathlib import Path

from hf_folder import save_hf_folder

CHAT_TEMPLATE = (
    "{% for message in messages %}{{ message['role'] }}: "
    "{% if message['content'] is string %}{{ message['content'] }}"
    "{% else %}{% for part in message['content'] %}"
    "{% if part['type'] == 'image' %}<image>{% else %}{{ part['text'] }}{% endif %}"
    "{% endfor %}{% endif %}\n{% endfor %}"
    "{% if add_generation_prompt %}assistant:{% endif %}"
)

_SENTENCES = [
    "Walk forward along the path between the crop rows.",
    "Turn left when you see the red barn, then stop near the gate.",
    "Rotate right and move toward the greenhouse door.",
    "[FORWARD] [LEFT ROTATE] [RIGHT ROTATE] [STOP] [WAIT]",
    "The robot sees a field of wheat, a tree and a water tank.",
    "system: user: assistant: Thought: Action: subtask done doing pending",
]
SPECIALS = ["<pad>", "<s>", "</s>", "<image>"]


def build_tokenizer(chat_template: str = CHAT_TEMPLATE):
    """A byte-level BPE ``PreTrainedTokenizerFast`` trained on a few sentences."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=300,
        special_tokens=SPECIALS,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
    )
    tok.train_from_iterator(_SENTENCES * 4, trainer=trainer)
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        bos_token="<s>",
        eos_token="</s>",
        pad_token="<pad>",
        extra_special_tokens={"image_token": "<image>"},
    )
    fast.chat_template = chat_template
    return fast


def _llama_config(vocab_size: int, tokenizer):
    from transformers import LlamaConfig

    return LlamaConfig(
        vocab_size=vocab_size,
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=2,
        num_key_value_heads=2,
        max_position_embeddings=512,
        bos_token_id=tokenizer.bos_token_id,
        eos_token_id=tokenizer.eos_token_id,
        pad_token_id=tokenizer.pad_token_id,
    )


def build_tiny_vlm(folder: Path | str, *, seed: int = 0) -> Path:
    """Save a tiny LLaVA-style model and its processor into ``folder``; returns the folder."""
    import torch
    from transformers import (
        CLIPImageProcessor,
        CLIPVisionConfig,
        LlavaConfig,
        LlavaForConditionalGeneration,
        LlavaProcessor,
    )

    folder = Path(folder)
    torch.manual_seed(seed)
    tokenizer = build_tokenizer()
    image_token_id = tokenizer.convert_tokens_to_ids("<image>")
    vision = CLIPVisionConfig(
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=2,
        image_size=32,
        patch_size=8,
        projection_dim=32,
    )
    config = LlavaConfig(
        vision_config=vision,
        text_config=_llama_config(len(tokenizer), tokenizer),
        image_token_index=image_token_id,
        projector_hidden_act="gelu",
        vision_feature_select_strategy="default",
        vision_feature_layer=-1,
    )
    model = LlavaForConditionalGeneration(config).eval()
    model.generation_config.eos_token_id = tokenizer.eos_token_id
    model.generation_config.pad_token_id = tokenizer.pad_token_id
    image_processor = CLIPImageProcessor(
        size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32}
    )
    processor = LlavaProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        patch_size=8,
        vision_feature_select_strategy="default",
        chat_template=CHAT_TEMPLATE,
        num_additional_image_tokens=1,
    )
    return save_hf_folder(folder, model, processor)


def build_tiny_llm(folder: Path | str, *, seed: int = 0) -> Path:
    """Save a tiny text-only Llama and its tokenizer (with chat template) into ``folder``."""
    import torch
    from transformers import LlamaForCausalLM

    folder = Path(folder)
    torch.manual_seed(seed)
    tokenizer = build_tokenizer()
    model = LlamaForCausalLM(_llama_config(len(tokenizer), tokenizer)).eval()
    model.generation_config.eos_token_id = tokenizer.eos_token_id
    model.generation_config.pad_token_id = tokenizer.pad_token_id
    return save_hf_folder(folder, model, tokenizer)
