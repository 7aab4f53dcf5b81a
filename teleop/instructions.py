"""The instruction strings of the paper and the axial mode each one selects.

Base imitation data (paper Table "Instruction composition") has three forward surface
forms and one retraction form; deployment uses two canonical anchors. The frame counts
of the table are kept as the weights headless recording draws forward forms with."""

from __future__ import annotations

from twin.mode import Mode

FORWARD_NAVIGATION = "forward navigation"      # canonical deployment anchors
URGENT_RETRACTION = "urgent retraction"
CANONICAL = (FORWARD_NAVIGATION, URGENT_RETRACTION)

# base-table forward forms -> frames in the paper's base dataset (the one retraction
# form is URGENT_RETRACTION, 28,470 frames)
BASE_FORWARD_FRAMES = {
    "failed recovery navigation": 8344,
    "normal navigation": 6850,
    "successful recovery navigation": 1278,
}

_MODES = {**{k: Mode.ADVANCE for k in BASE_FORWARD_FRAMES}, FORWARD_NAVIGATION: Mode.ADVANCE,
          URGENT_RETRACTION: Mode.RETRACT}


def mode_of(instruction: str) -> Mode:
    """The axial mode of a known instruction string."""
    try:
        return _MODES[instruction]
    except KeyError:
        raise ValueError(f"unknown instruction {instruction!r}; known: {sorted(_MODES)}") from None
