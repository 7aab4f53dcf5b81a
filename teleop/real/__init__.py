"""Real-robot sessions: the platform's own schema with separate camera and command
streams (`session`), import and export of an MP4 plus a host-loop CSV (`mp4_csv`), the
endoscope's field of view in a lab camera's frames (`field_of_view`), twin-made sessions
with known distortions (`real_like`), a real session played through the twin and measured
(`compare`), held to its similarity floor (`regression`), and the motor calibration fitted
from it (`calibrate`).

Imports `twin` and `teleop.errors`; nothing of the app, devices or sessions."""
