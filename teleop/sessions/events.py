"""Enums for what happens during a session: the control events a device raises, the
kinds of entry in a session's event log, and who is in control."""

from __future__ import annotations

from enum import Enum


class ControlEvent(str, Enum):
    """Raised by a device (a key, a button, a script line) for the control loop."""

    MONITOR_ALARM = "monitor_alarm"      # simulated physiology alarm: urgent trigger
    SPEECH = "speech"                    # simulated utterance ("stop, pull back")
    RESUME_FORWARD = "resume_forward"    # operator confirms forward navigation again
    HANDOFF = "handoff"                  # give control to the autopilot (the policy)
    TAKEOVER = "takeover"                # operator takes control back
    RELEASE = "release"                  # the autopilot hands control back (a fault)
    NEW_EPISODE = "new_episode"          # end this episode, reset the twin
    TOGGLE_RECORD = "toggle_record"
    QUIT = "quit"


class LogKind(str, Enum):
    """Kinds of entry in a session's `events/` log."""

    EPISODE_START = "episode_start"
    EPISODE_END = "episode_end"
    MONITOR = "monitor"
    SPEECH = "speech"
    INSTRUCTION = "instruction"          # the active instruction changed
    HANDOFF = "handoff"
    TAKEOVER = "takeover"
    RECORDING = "recording"              # recording paused or resumed
    SUPERVISOR = "supervisor"            # a trigger-supervisor decision (accepted or rejected)
    INTERVENTION = "intervention"        # the runtime's safety clamp or motor limit changed an action
    FAULT = "fault"                      # the policy raised or returned non-finite actions
    RELEASE = "release"                  # the autopilot handed control back to the operator
    BACKOFF = "backoff"                  # the demonstrator eased off or pulled back on purpose, with its reason
    NOTE = "note"


class Source(str, Enum):
    """Who produced a step's action."""

    TELEOP = "teleop"
    DEMONSTRATOR = "expert"      # the session format's word for the demonstrator
    POLICY = "policy"
    REAL = "real"                        # a step of a real-robot session
