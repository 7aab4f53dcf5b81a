"""Teleop layer: input devices (keyboard, gamepad, input script, expert), the control
loop, the HDF5 session format (schema, writer, reader), headless recording, replay of
sessions against the twin with a pytest plugin, and the teleop window. Imports `twin`,
never `endolift`: the policy plugs in as a `teleop.devices.Device`."""
