"""Real-robot sessions: the platform's own schema with separate camera and command
streams (`session`), import and export of an MP4 plus a host-loop CSV (`mp4_csv`),
twin-made sessions with known distortions (`real_like`), a real session played through
the twin and measured (`compare`), and the motor calibration fitted from it
(`calibrate`).

Imports `twin` and `teleop.errors`; nothing of the app, devices or sessions."""
