"""Sessions: one HDF5 file per session, declared once (`schema`), written so that a
crash loses at most the last second (`writer`), read without ever writing (`reader`),
split by episode (`splits`), with the enums of its event log (`events`). Replay against
the twin (`replay`) and its pytest plugin (`pytest_plugin`), and the pictures made from
a file alone (`contact_sheet`, `video`).

Imports `twin` and `teleop.errors`; the plugin also replays real-robot sessions
through `teleop.real`. Nothing of the app or devices."""
