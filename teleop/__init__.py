"""Teleoperation layer (input devices, session format, recorder, replay, viewer).
May import `twin`; nothing here yet beyond the package itself."""
