"""Streaming ``[B, T]`` windows of ldd datasets for dynamics pretraining."""
from .stream import StreamCursor, WindowStream, shard_index
from .vocab import (
    PAD_ID,
    UNK_ID,
    VOCAB_VERSION,
    Vocab,
    build_vocab,
    cache_name,
    load_vocab,
    manifest_fingerprint,
    tokenize,
)

__all__ = ["PAD_ID", "UNK_ID", "VOCAB_VERSION", "StreamCursor", "Vocab", "WindowStream", "build_vocab",
           "cache_name", "load_vocab", "manifest_fingerprint", "shard_index", "tokenize"]
