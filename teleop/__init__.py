"""The teleop layer: driving the twin, and the files it makes. Imports `twin`, never
`endolift`: the policy plugs in as a `teleop.devices.Device` and its supervisor as a
`teleop.supervision.Supervisor`.

    devices/      keyboard, gamepad, input script, the demonstrator as a device
    sessions/     HDF5 session schema, writer, reader, splits, event enums, replay,
                  pytest plugin, contact sheet, session video
    real/         real-robot sessions: schema, MP4+CSV import/export, real-like
                  sessions, compare against the twin, motor calibration
    (top)         the app: control loop, supervision interface, instructions, headless
                  recording, the teleop window and its app, pacing, bench, CLI, the
                  Gymnasium environment and its registration, Ray tasks

Inside: sessions and real import neither the app nor devices; devices import the
session event enums; the app imports all three."""
