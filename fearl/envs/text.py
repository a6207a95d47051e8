"""A fixed word-level tokenizer for environment instructions.

The vocabulary is a literal list (not derived from the prompts at import time)
so token ids never change when prompts are added; a test checks that every
shipped instruction is covered (no unknown tokens).

Token ids: ``0`` = padding, ``1`` = unknown word, ``2..`` = :data:`WORDS` in
order.  Text is lower-cased and split into runs of letters or of digits
(punctuation is dropped: ``"zero-marked (0)."`` -> ``zero marked 0``).
Sequences are truncated/padded to :data:`MAX_TOKENS`.

Light module: numpy only (gymnasium is imported inside :func:`instruction_space`).
"""

from __future__ import annotations

import re
import string

import numpy as np

PAD_ID = 0
UNK_ID = 1
MAX_TOKENS = 32
MAX_INSTRUCTION_CHARS = 128

# Sorted; ids are 2 + position.  APPEND ONLY if it ever has to grow (ids are part of trained models).
WORDS: tuple[str, ...] = (
    '0', '1', '2', '3', '4', '5', '6', '7', '8', '9', 'a', 'agent', 'an', 'and', 'approach', 'area', 'arrive',
    'at', 'avoid', 'backward', 'black', 'blue', 'boundary', 'box', 'by', 'circle', 'circles', 'colored',
    'coloured', 'containing', 'destination', 'digit', 'dog', 'dot', 'dots', 'down', 'drive', 'eight', 'find',
    'first', 'five', 'flag', 'flags', 'forward', 'four', 'from', 'get', 'go', 'goal', 'goals', 'gray', 'green',
    'grey', 'head', 'hitting', 'in', 'inside', 'into', 'is', 'it', 'labeled', 'labelled', 'left', 'location',
    'marked', 'marker', 'markers', 'move', 'navigate', 'near', 'nine', 'number', 'numbered', 'obstacle',
    'obstacles', 'of', 'on', 'one', 'orange', 'place', 'please', 'point', 'proceed', 'purple', 'quadruped',
    'reach', 'red', 'region', 'regions', 'right', 'robot', 'room', 'safely', 'seven', 'six', 'spot', 'square',
    'stop', 'stretch', 'target', 'targets', 'task', 'that', 'the', 'then', 'there', 'this', 'three', 'to',
    'touch', 'toward', 'towards', 'travel', 'turn', 'two', 'up', 'walk', 'wall', 'walls', 'white', 'with',
    'without', 'yellow', 'you', 'your', 'zero', 'zone', 'zones',
)  # fmt: skip

VOCAB: dict[str, int] = {w: i + 2 for i, w in enumerate(WORDS)}
VOCAB_SIZE: int = len(WORDS) + 2  # ids are in [0, VOCAB_SIZE - 1]

# Characters the ``instruction`` Text space admits (letters, digits, space, punctuation).
INSTRUCTION_CHARSET: str = string.ascii_letters + string.digits + " .,;:!?'()-"

_WORD_RE = re.compile(r"[a-z]+|[0-9]+")


def words(text: str) -> list[str]:
    """Lower-cased word/number pieces of ``text`` (punctuation dropped)."""
    return _WORD_RE.findall(text.lower())


def tokenize(text: str, max_tokens: int = MAX_TOKENS) -> np.ndarray:
    """Token ids of ``text``.

    Args:
        text: an instruction.
        max_tokens: output length; longer texts are truncated.

    Returns:
        ``np.ndarray`` of dtype int64 and shape ``(max_tokens,)``: ids of the
        words in order (``UNK_ID`` for out-of-vocabulary words), then ``PAD_ID``.
    """
    ids = [VOCAB.get(w, UNK_ID) for w in words(text)][:max_tokens]
    out = np.zeros(max_tokens, dtype=np.int64)
    out[: len(ids)] = ids
    return out


def detokenize(ids) -> str:
    """Inverse of :func:`tokenize` up to case and punctuation (``<unk>`` for 1; pads dropped)."""
    out = []
    for i in np.asarray(ids, dtype=np.int64).reshape(-1):
        if i == PAD_ID:
            continue
        out.append("<unk>" if i == UNK_ID or not 2 <= i < VOCAB_SIZE else WORDS[i - 2])
    return " ".join(out)


def instruction_space():
    """The ``gymnasium.spaces.Text`` of the ``instruction`` observation key."""
    from gymnasium import spaces

    return spaces.Text(max_length=MAX_INSTRUCTION_CHARS, min_length=1, charset=INSTRUCTION_CHARSET)


def tokens_space():
    """The ``gymnasium.spaces.Box`` of the ``instruction_tokens`` observation key: int64, ``(MAX_TOKENS,)``."""
    from gymnasium import spaces

    return spaces.Box(0, VOCAB_SIZE - 1, (MAX_TOKENS,), dtype=np.int64)
