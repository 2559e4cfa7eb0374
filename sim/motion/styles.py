"""Gesture styles held out of training by design: the generalisation split of issue 13.

Every participant performs each gesture in one of a few discrete styles (``Participant.style``,
drawn from the participant's seed). To measure recognition on motion the training data never
showed, one style of each styled gesture is held out (``HELD_OUT``, chosen to differ from the
other styles in what the camera sees: hand height, which joints move, one hand or two):

- ``"natural"``: each person's own styles (the pools as drawn);
- ``"without-held-out"``: a take whose natural style is the held-out one is performed in one of
  the other styles instead (drawn from the take's seed), so no window shows a held-out style;
- ``"held-out"``: every take of a styled gesture is performed in its held-out style;
- ``"any"``: every take of a styled gesture is performed in a style drawn uniformly from all of the
  gesture's styles (from the take's seed), so a training set shows every style the generator draws,
  not only those its few people happen to have (of the lab pool only lab10, a validation person,
  scratches the side of the head).

``idle`` and ``handshake`` have no discrete style and are performed naturally in every mode.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sim.motion.participants import Participant

STYLE_MODES = ("natural", "without-held-out", "held-out", "any")

# gesture -> (the Participant.style key, every style the generator draws)
STYLE_CHOICES: dict[str, tuple[str, tuple[str, ...]]] = {
    "wave": ("wave", ("forearm", "wrist", "arm", "low")),
    "come": ("come", ("palm_up", "forearm", "fingers")),
    "stop": ("stop", ("chest", "face", "low")),
    "phone_call": ("phone", ("phone", "y_shape")),
    "scratch_head": ("scratch", ("top", "side", "back")),
    "occupied": ("occupied", ("typing", "one_hand")),
    "salute": ("salute", ("crisp", "casual")),
    "thumbs_up": ("thumbs", ("one", "two")),
}

# The style of each gesture that a "without-held-out" training set never shows.
HELD_OUT: dict[str, str] = {
    "wave": "wrist",          # only the hand moves; the other waves swing the forearm or the arm
    "come": "fingers",        # a finger curl; the others move the palm or the forearm
    "stop": "face",           # the palm at face height; the others at the chest or low
    "phone_call": "y_shape",  # thumb and little finger spread at the ear; the other holds a phone
    "scratch_head": "side",   # the side of the head; the others the top or the back
    "occupied": "one_hand",   # one hand on a device; the other types with two
    "salute": "casual",       # a loose salute; the other is crisp
    "thumbs_up": "two",       # both thumbs; the other one thumb
}


def restyle(person: Participant, gesture: str, mode: str, seed: int) -> Participant:
    """``person`` performing ``gesture`` in the style ``mode`` asks for (see the module docstring)."""
    if mode not in STYLE_MODES:
        raise ValueError(f"styles: unknown mode {mode!r}; known: {', '.join(STYLE_MODES)}")
    if mode == "natural" or gesture not in STYLE_CHOICES:
        return person
    key, choices = STYLE_CHOICES[gesture]
    held = HELD_OUT[gesture]
    if mode == "any":
        value = choices[int(np.random.default_rng([seed, 11]).integers(len(choices)))]
    elif mode == "held-out":
        value = held
    elif person.style[key] != held:
        return person
    else:
        others = [c for c in choices if c != held]
        value = others[int(np.random.default_rng([seed, 7]).integers(len(others)))]
    return replace(person, style={**person.style, key: value})
