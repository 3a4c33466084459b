"""An image + text processor for Qwen2-VL-class policies, built without torchvision.

``Qwen2VLProcessor`` insists on a video processor, which needs torchvision (it does not
import beside the CPU torch). Image-only use needs none, so this subclass
drops that attribute; it tokenises, expands image placeholders, saves and loads like the
original, and TRL takes it as ``processing_class``.
"""

from __future__ import annotations

from typing import Any

from transformers import Qwen2VLProcessor


class ImageTextProcessor(Qwen2VLProcessor):
    """``Qwen2VLProcessor`` without the video processor."""

    def __init__(self, image_processor: Any = None, tokenizer: Any = None,
                 chat_template: str | None = None, **kwargs: Any) -> None:
        super().__init__(image_processor, tokenizer, None, chat_template=chat_template, **kwargs)


def image_text_processor(tokenizer: Any, image_processor: Any) -> ImageTextProcessor:
    """The processor of a policy's tokenizer (with its chat template) and image processor."""
    return ImageTextProcessor(image_processor=image_processor, tokenizer=tokenizer,
                              chat_template=tokenizer.chat_template)
