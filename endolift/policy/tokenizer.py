"""An offline tokenizer for the CPU preset: byte-level BPE (Hugging Face `tokenizers`)
fitted on the prompt template and the instruction pools, so any text, Chinese and
typos included, tokenizes, and nothing is downloaded. Saved with each checkpoint; the
paper preset uses PaliGemma 2's own tokenizer from its weights folder."""

from __future__ import annotations

from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import PreTrainedTokenizerFast

SPECIALS = ["<pad>", "<bos>", "<eos>", "<image>"]      # ids 0..3


def build_tokenizer(vocab_size: int, corpus: list[str]) -> PreTrainedTokenizerFast:
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=SPECIALS, show_progress=False,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    tok.train_from_iterator(corpus, trainer=trainer)
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", bos_token="<bos>", eos_token="<eos>",
                                   additional_special_tokens=["<image>"])
