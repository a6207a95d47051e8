"""Language instructions for the FEARL environments.

The Playground prompts are the paper's 30 prompts, verbatim (appendix
"Language Descriptions"): ten phrasings for each of the three goals.  The
paper gives no prompts for Indoor and Outdoor Navigation (Outdoor's policy sees
a one-hot target index); the templates below are FEARL's own goal-naming
instructions so every env has an ``instruction`` observation.

Goal index ``k`` is always: 0 = red (digit 0), 1 = green (digit 1),
2 = blue (digit 2).
"""

from __future__ import annotations

import numpy as np

GOAL_COLORS: tuple[str, str, str] = ("red", "green", "blue")
GOAL_DIGIT_WORDS: tuple[str, str, str] = ("zero", "one", "two")

# Paper appendix "Language Descriptions" -- verbatim, index = target.
PLAYGROUND_PROMPTS: tuple[tuple[str, ...], ...] = (
    (
        "Reach the red circle with a black number zero (0) inside it.",
        "Move to the red circle labeled 0.",
        "Navigate to the red target marked with zero.",
        "Go toward the red goal with the digit 0.",
        "Your task is to touch the red circle labeled 0.",
        "Approach the red dot containing a black 0.",
        "Find and reach the red zero-marked circle.",
        "Drive the agent to the red goal labeled zero.",
        "Head to the red circle with a number zero inside.",
        "Move the agent to the red destination marked 0.",
    ),
    (
        "Reach the green circle with a black number one (1) inside it.",
        "Move to the green circle labeled 1.",
        "Navigate to the green target marked with one.",
        "Go toward the green goal with the digit 1.",
        "Your task is to touch the green circle labeled 1.",
        "Approach the green dot containing a black 1.",
        "Find and reach the green one-marked circle.",
        "Drive the agent to the green goal labeled one.",
        "Head to the green circle with a number one inside.",
        "Move the agent to the green destination marked 1.",
    ),
    (
        "Reach the blue circle with a black number two (2) inside it.",
        "Move to the blue circle labeled 2.",
        "Navigate to the blue target marked with two.",
        "Go toward the blue goal with the digit 2.",
        "Your task is to touch the blue circle labeled 2.",
        "Approach the blue dot containing a black 2.",
        "Find and reach the blue two-marked circle.",
        "Drive the agent to the blue goal labeled two.",
        "Head to the blue circle with a number two inside.",
        "Move the agent to the blue destination marked 2.",
    ),
)

# FEARL's own templates (the paper is silent).  Placeholders: {color},
# {digit} (e.g. "0") and {word} (e.g. "zero").
INDOOR_TEMPLATES: tuple[str, ...] = (
    "Go to the {color} region.",
    "Navigate to the {color} goal area.",
    "Drive the robot to the {color} zone.",
    "Move to the {color} target region.",
    "Reach the {color} goal region.",
    "Head to the {color} area of the room.",
    "Find the {color} region and stop there.",
    "Your task is to reach the {color} zone.",
)

OUTDOOR_TEMPLATES: tuple[str, ...] = (
    "Walk to the {color} target.",
    "Go to the {color} marker labeled {digit}.",
    "Reach target number {word}.",
    "Head to the {color} flag.",
    "Navigate the robot dog to the {color} goal.",
    "Walk the quadruped to the {color} target marked {digit}.",
    "Move to target {digit}.",
    "Your task is to reach the {color} marker.",
)

# Colour words for the language SFT's ``vocabulary = "synonyms"`` (FEARL's own list, fixed before any
# evaluation with it): the goal's base colour first, then shades a user may name it by.  Paraphrase
# sets used to judge grounding must use words outside this list (``models/indoor_sft/
# held_out_instructions_v2.tsv`` does).
COLOR_SYNONYMS: tuple[tuple[str, ...], ...] = (
    ("red", "scarlet", "ruby", "cherry", "maroon", "brick red"),
    ("green", "lime", "olive", "jade", "forest green", "grass green"),
    ("blue", "azure", "cobalt", "sapphire", "sky blue", "royal blue"),
)

_ENV_TEMPLATES = {"indoor": INDOOR_TEMPLATES, "outdoor": OUTDOOR_TEMPLATES}
ENV_NAMES: tuple[str, ...] = ("playground", "indoor", "outdoor")


def instructions(env: str, goal: int, *, colors: str = "base", template: int | None = None) -> tuple[str, ...]:
    """All instructions naming ``goal`` in environment ``env``.

    Args:
        env: ``"playground"``, ``"indoor"`` or ``"outdoor"``.
        goal: target index 0 (red), 1 (green) or 2 (blue).
        colors: ``"base"`` (the goal's colour word) or ``"synonyms"`` (each word of
            :data:`COLOR_SYNONYMS` in turn; Indoor / Outdoor templates only).
        template: only this template index (Indoor / Outdoor).

    Returns:
        The instruction strings, in a fixed order (template-major).
    """
    goal = int(goal)
    if goal not in (0, 1, 2):
        raise ValueError(f"goal index must be 0, 1 or 2, got {goal}")
    if colors not in ("base", "synonyms"):
        raise ValueError(f"colors must be 'base' or 'synonyms', got {colors!r}")
    if env == "playground":
        if colors != "base" or template is not None:
            raise ValueError("playground's prompts are the paper's 30, verbatim: no templates, no synonyms")
        return PLAYGROUND_PROMPTS[goal]
    try:
        templates = _ENV_TEMPLATES[env]
    except KeyError:
        raise ValueError(f"unknown env {env!r}; expected one of {ENV_NAMES}") from None
    if template is not None:
        templates = (templates[template],)
    words = COLOR_SYNONYMS[goal] if colors == "synonyms" else (GOAL_COLORS[goal],)
    out: list[str] = []
    for t in templates:
        fills = words if "{color}" in t else words[:1]
        out += [t.format(color=w, digit=str(goal), word=GOAL_DIGIT_WORDS[goal]) for w in fills]
    return tuple(out)


def sample_instruction(env: str, goal: int, rng: np.random.Generator) -> str:
    """One instruction for ``goal``, drawn uniformly with ``rng`` (seeded -> reproducible)."""
    options = instructions(env, goal)
    return options[int(rng.integers(len(options)))]


def all_instructions() -> tuple[str, ...]:
    """Every instruction of every env and goal (used to check vocabulary coverage)."""
    return tuple(s for env in ENV_NAMES for g in range(3) for s in instructions(env, g))
