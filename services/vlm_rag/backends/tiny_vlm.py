"""A tiny, randomly initialised image-text-to-text model, built offline, for tests and GPU checks.

    path = build_tiny_vlm(tmp_dir / "tiny-vlm")     # config, safetensors, tokenizer, processor
    backend = vlm.build(CameraCalibration(), {"model": str(path), "quantization": "none"})

It exercises the whole ``vlm`` path (``AutoProcessor`` and ``AutoModelForImageTextToText`` from
a local directory, chat template, image preprocessing, greedy generation, decoding) in seconds
on a CPU; its replies are junk, since its weights are random.

Why LLaVA and not Molmo2: transformers 5.x implements ``Molmo2ImageProcessor`` only on the
torchvision backend (there is no PIL variant), and torchvision is not part of this project's
environment, so a Molmo2 processor cannot be built or loaded here. LLaVA (a CLIP vision tower, a
linear projector, a Llama decoder) has a PIL image processor (``CLIPImageProcessorPil``), needs
only one special token (``<image>``), and its linear layers are what bitsandbytes replaces by
``Linear4bit``, so the same directory serves the CPU tests and the 4-bit CUDA check.

The tokenizer is a word-level vocabulary built with the ``tokenizers`` library from the words
of the pointing prompts, the chat template and the Molmo pointing syntax, wrapped in
``PreTrainedTokenizerFast``; nothing is downloaded.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

from services.vlm_rag.pointing import pointing_prompt

logger = logging.getLogger(__name__)

IMAGE_TOKEN = "<image>"
SPECIAL_TOKENS = ("<pad>", "<unk>", "<s>", "</s>", IMAGE_TOKEN)
# the vision tower's input side and patch [px]: (28 / 14)^2 = 4 image tokens per frame
IMAGE_SIZE_PX = 28
PATCH_SIZE_PX = 14
# hidden sizes are multiples of 64, the bitsandbytes 4-bit block size
HIDDEN = 64
INTERMEDIATE = 128

CHAT_TEMPLATE = (
    "{% for message in messages %}"
    "{{ message['role'] | upper }} : "
    "{% for part in message['content'] %}"
    "{% if part['type'] == 'image' %}<image> "
    "{% elif part['type'] == 'text' %}{{ part['text'] }} {% endif %}"
    "{% endfor %}"
    "{% endfor %}"
    "{% if add_generation_prompt %}ASSISTANT : {% endif %}"
)


def _vocabulary() -> list[str]:
    """Every word the prompts, the template and Molmo's pointing replies are made of."""
    text = " ".join(pointing_prompt(k, s) for k in ("tall", "short") for s in ("molmo", "json"))
    text += ' USER ASSISTANT SYSTEM : < > / = " points point coords alt x y x1 y1 x2 y2 none'
    words = set(re.findall(r"\w+|[^\w\s]", text))
    words |= {str(d) for d in range(10)}
    return [*SPECIAL_TOKENS, *sorted(words)]


def build_tokenizer() -> object:
    """A word-level ``PreTrainedTokenizerFast`` with the special tokens LLaVA needs."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    vocab = {word: i for i, word in enumerate(_vocabulary())}
    core = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    core.pre_tokenizer = pre_tokenizers.Split(r"\w+|[^\w\s]", behavior="isolated")
    core.decoder = decoders.WordPiece(prefix="##", cleanup=False)
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=core,
        bos_token="<s>",
        eos_token="</s>",
        unk_token="<unk>",
        pad_token="<pad>",
        extra_special_tokens={"image_token": IMAGE_TOKEN},
    )
    tokenizer.add_special_tokens({"additional_special_tokens": [IMAGE_TOKEN]})
    return tokenizer


def build_tiny_vlm(path: Path | str, seed: int = 0) -> Path:
    """Write a tiny random LLaVA (model, tokenizer, processor, chat template) to ``path``."""
    import torch
    from transformers import (
        CLIPImageProcessorPil,
        CLIPVisionConfig,
        LlamaConfig,
        LlavaConfig,
        LlavaForConditionalGeneration,
        LlavaProcessor,
    )

    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    tokenizer = build_tokenizer()
    vocab_size = len(tokenizer)  # type: ignore[arg-type]
    image_token_id = tokenizer.convert_tokens_to_ids(IMAGE_TOKEN)  # type: ignore[attr-defined]

    config = LlavaConfig(
        vision_config=CLIPVisionConfig(
            hidden_size=HIDDEN,
            intermediate_size=INTERMEDIATE,
            num_hidden_layers=2,
            num_attention_heads=2,
            image_size=IMAGE_SIZE_PX,
            patch_size=PATCH_SIZE_PX,
            projection_dim=HIDDEN,
        ),
        text_config=LlamaConfig(
            vocab_size=vocab_size,
            hidden_size=HIDDEN,
            intermediate_size=INTERMEDIATE,
            num_hidden_layers=2,
            num_attention_heads=2,
            num_key_value_heads=2,
            max_position_embeddings=512,
            bos_token_id=tokenizer.bos_token_id,  # type: ignore[attr-defined]
            eos_token_id=tokenizer.eos_token_id,  # type: ignore[attr-defined]
            pad_token_id=tokenizer.pad_token_id,  # type: ignore[attr-defined]
        ),
        image_token_index=image_token_id,
        image_seq_length=(IMAGE_SIZE_PX // PATCH_SIZE_PX) ** 2,
        vision_feature_select_strategy="default",
        vision_feature_layer=-1,
    )
    torch.manual_seed(seed)
    model = LlavaForConditionalGeneration(config)
    model.generation_config.pad_token_id = tokenizer.pad_token_id  # type: ignore[attr-defined]
    model.save_pretrained(out)

    image_processor = CLIPImageProcessorPil(
        size={"shortest_edge": IMAGE_SIZE_PX},
        crop_size={"height": IMAGE_SIZE_PX, "width": IMAGE_SIZE_PX},
    )
    processor = LlavaProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        patch_size=PATCH_SIZE_PX,
        vision_feature_select_strategy="default",
        num_additional_image_tokens=1,
        chat_template=CHAT_TEMPLATE,
    )
    processor.save_pretrained(out)
    logger.info("tiny VLM (LLaVA, %d-word vocabulary) written to %s", vocab_size, out)
    return out
