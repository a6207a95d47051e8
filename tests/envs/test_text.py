import hashlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fearl.envs import prompts, text


def test_every_shipped_instruction_is_in_vocabulary():
    for s in prompts.all_instructions():
        ids = text.tokenize(s)
        n = len(text.words(s))
        assert 0 < n <= text.MAX_TOKENS
        assert np.all(ids[:n] >= 2), s  # no pad, no unknown
        assert np.all(ids[n:] == text.PAD_ID)


def test_tokenize_shape_dtype_and_known_ids():
    ids = text.tokenize("Move to the red circle labeled 0.")
    assert ids.dtype == np.int64 and ids.shape == (32,)
    assert text.detokenize(ids) == "move to the red circle labeled 0"
    assert ids[0] == text.VOCAB["move"] and ids[6] == text.VOCAB["0"]


def test_punctuation_and_case_are_dropped():
    a = text.tokenize("Find and reach the red zero-marked circle.")
    b = text.tokenize("find AND reach the red zero marked circle")
    np.testing.assert_array_equal(a, b)


def test_unknown_words_and_truncation():
    ids = text.tokenize("go to the turquoise goal")
    assert ids[3] == text.UNK_ID
    long = " ".join(["red"] * 40)
    ids = text.tokenize(long)
    assert ids.shape == (32,) and np.all(ids == text.VOCAB["red"])
    assert text.tokenize("", max_tokens=5).tolist() == [0, 0, 0, 0, 0]


def test_vocabulary_is_frozen():
    # ids are baked into trained models: changing the list must be a conscious decision
    assert list(text.WORDS) == sorted(set(text.WORDS))
    assert text.VOCAB_SIZE == len(text.WORDS) + 2 == 130
    digest = hashlib.sha256("\n".join(text.WORDS).encode()).hexdigest()
    assert digest == "dcb997014c45456389b526d14e974ea9a23b27be7b741c3c08f70bd96148bab9"
    assert text.VOCAB["red"] == 88 and text.VOCAB["zero"] == 127


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=300))
def test_tokenize_any_text_in_range(s):
    ids = text.tokenize(s)
    assert ids.shape == (32,) and ids.dtype == np.int64
    assert ids.min() >= 0 and ids.max() <= text.VOCAB_SIZE - 1
    # padding only at the end
    nz = np.flatnonzero(ids == 0)
    if nz.size:
        assert np.all(ids[nz[0]:] == 0)


def test_spaces_contain_every_instruction():
    pytest.importorskip("gymnasium")
    sp, tok = text.instruction_space(), text.tokens_space()
    for s in prompts.all_instructions():
        assert sp.contains(s), s
        assert tok.contains(text.tokenize(s))
    assert not sp.contains("")


def test_instruction_templates_name_the_goal():
    for env in ("indoor", "outdoor"):
        for g, color in enumerate(prompts.GOAL_COLORS):
            for s in prompts.instructions(env, g):
                words = text.words(s)
                assert color in words or str(g) in words or prompts.GOAL_DIGIT_WORDS[g] in words, s
                others = {c for c in prompts.GOAL_COLORS if c != color}
                assert not others & set(words), s
    with pytest.raises(ValueError):
        prompts.instructions("nowhere", 0)
    with pytest.raises(ValueError):
        prompts.instructions("indoor", 3)


def test_colour_synonyms_fill_the_templates():
    for env in ("indoor", "outdoor"):
        for g, words in enumerate(prompts.COLOR_SYNONYMS):
            assert words[0] == prompts.GOAL_COLORS[g]
            base, syn = prompts.instructions(env, g), prompts.instructions(env, g, colors="synonyms")
            assert set(base) <= set(syn)
            for k, t in enumerate(base):  # template k with the base word, then its shades (once if no {color})
                assert prompts.instructions(env, g, template=k) == (t,)
                many = prompts.instructions(env, g, colors="synonyms", template=k)
                assert many[0] == t and len(many) in (1, len(words))
            others = {w for h, ws in enumerate(prompts.COLOR_SYNONYMS) if h != g for w in ws}
            assert not any(w in s for s in syn for w in others if w not in words)
    with pytest.raises(ValueError, match="colors"):
        prompts.instructions("indoor", 0, colors="all")
    with pytest.raises(ValueError, match="playground"):
        prompts.instructions("playground", 0, colors="synonyms")


def test_sample_instruction_is_seeded():
    a = [prompts.sample_instruction("playground", 1, np.random.default_rng(7)) for _ in range(3)]
    assert len(set(a)) == 1 and a[0] in prompts.PLAYGROUND_PROMPTS[1]
