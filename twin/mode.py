"""The axial mode an instruction selects (a_fwd < 0 advances). A module of its own,
importing nothing, so that the policy and the instruction vocabulary load without the
simulator."""

from __future__ import annotations

from enum import Enum


class Mode(str, Enum):
    ADVANCE = "advance"     # forward navigation: a_fwd < 0 expected
    RETRACT = "retract"     # urgent retraction: a_fwd > 0 expected

    @property
    def other(self) -> "Mode":
        return Mode.RETRACT if self is Mode.ADVANCE else Mode.ADVANCE
