"""MiniVLA's tokenizer: a byte-level BPE trained here, with 256 action tokens at the end.

Byte-level BPE so that any text (an unseen concept name, a unicode command) tokenises;
the action tokens occupy the last ``n_action_bins`` ids, as in OpenVLA.
"""

from __future__ import annotations

from collections.abc import Iterable

from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers
from transformers import PreTrainedTokenizerFast

SPECIAL_TOKENS = ["<pad>", "<s>", "</s>", "<unk>"]


def train_tokenizer(corpus: Iterable[str], vocab_size: int = 1024,
                    n_action_bins: int = 256) -> PreTrainedTokenizerFast:
    """Train the BPE on ``corpus`` and append ``n_action_bins`` action tokens.

    The returned tokenizer prepends ``<s>`` (id 1) to every encoding, as Llama's does.
    """
    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size, special_tokens=SPECIAL_TOKENS,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False,
    )
    tok.train_from_iterator(corpus, trainer=trainer)
    tok.post_processor = processors.TemplateProcessing(
        single="<s> $A", pair="<s> $A $B", special_tokens=[("<s>", tok.token_to_id("<s>"))],
    )
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok, bos_token="<s>", eos_token="</s>", pad_token="<pad>",
        unk_token="<unk>", padding_side="right",
    )
    # Pad the BPE part to exactly vocab_size so action ids are vocab_size + k.
    filler = [f"<unused_{i}>" for i in range(vocab_size - len(fast))]
    if filler:
        fast.add_tokens(filler, special_tokens=True)
    fast.add_tokens([f"<act_{i}>" for i in range(n_action_bins)], special_tokens=True)
    return fast
