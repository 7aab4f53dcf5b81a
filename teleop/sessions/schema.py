"""The session file format, declared once: the writer validates against it, the reader
checks old files against it, and docs/session_format.md documents every entry of it
(a test keeps the page and this module in step).

Version rule: a reader reads every file of its major version; a minor bump only adds
entries, so older readers skip them. A file of a newer major version is refused."""

from __future__ import annotations

from dataclasses import dataclass

FORMAT_NAME = "endolift-twin-session"
FORMAT_VERSION = "1.4"          # 1.1: steps/label (DAgger rounds); 1.2: steps/label_other;
                                # 1.3: steps/frame_latency_steps; 1.4: steps/tip_rest_pos (a moving wall)
MAJOR = int(FORMAT_VERSION.split(".")[0])

ACTION_SCALE = (60.0, 150.0, 150.0)     # normalization of [a_fwd, a_ud, a_lr] (paper)
FRAME_SHAPE = (480, 480, 3)
STR = "str"                              # variable-length UTF-8 string
# the frame filters a writer offers (`writer.COMPRESSORS`); the first is the default
FRAME_COMPRESSIONS = ("blosc-lz4-bitshuffle", "blosc-zstd-bitshuffle", "lzf", "none")


@dataclass(frozen=True)
class Entry:
    name: str              # path in the file
    dtype: str             # numpy dtype string, or STR
    shape: tuple           # per-row shape (datasets grow along a first, row axis)
    unit: str
    doc: str
    optional: bool = False


# one row per control step, every episode of the session one after the other
STEPS = (
    Entry("steps/index", "int64", (), "-", "global step number in the session (LeRobot `index`)"),
    Entry("steps/episode_index", "int32", (), "-", "episode the step belongs to (row of `episodes/`)"),
    Entry("steps/frame_index", "int32", (), "-", "step number inside its episode, from 0"),
    Entry("steps/timestamp", "float64", (), "s", "nominal time in the episode: frame_index / control_hz"),
    Entry("steps/wall_time", "float64", (), "s (Unix)", "real time the step was commanded; a late step is late here"),
    Entry("steps/action", "float64", (3,), "motor units", "commanded [a_fwd, a_ud, a_lr]; a_fwd < 0 advances"),
    Entry("steps/action_norm", "float32", (3,), "-", "action / ACTION_SCALE [60, 150, 150]"),
    Entry("steps/prev_action", "float64", (3,), "motor units", "action executed at the previous step (0 at the start)"),
    Entry("steps/executed_action", "float64", (3,), "motor units", "action after the motor limits (what moved)"),
    Entry("steps/clipped", "bool", (), "-", "the commanded action was beyond a motor limit"),
    Entry("steps/motors", "float64", (4,), "motor units", "M1..M4 targets after the step (M2 = -M1)"),
    Entry("steps/tip_pos", "float64", (3,), "m", "camera position after the step, phantom frame"),
    Entry("steps/tip_rest_pos", "float64", (3,), "m", "camera position carried back to the still lumen (the motion "
          "of the lumen's centre there removed): where task checks, the demonstrator and the route cue see the tip; "
          "written when the wall moves (twin_config tissue.motion), else it is tip_pos", optional=True),
    Entry("steps/tip_quat", "float64", (4,), "- (x, y, z, w)", "camera orientation (x right, y down, z forward)"),
    Entry("steps/depth", "float64", (), "mm", "achieved insertion depth (0: start region centre)"),
    Entry("steps/bend", "float64", (2,), "deg", "achieved bend (up/down, left/right)"),
    Entry("steps/contact_force", "float32", (), "N", "normal force scope-wall, mean over the step"),
    Entry("steps/tip_contact_force", "float32", (), "N", "the part of it on the bending section and tip"),
    Entry("steps/wall_indent", "float32", (), "mm", "deepest wall indentation in the step"),
    Entry("steps/state", "float64", ("S",), "SI, units", "twin state after the step (attr `state_names`)"),
    Entry("steps/instruction", STR, (), "-", "active language instruction (the LeRobot task string)"),
    Entry("steps/mode", STR, (), "-", "axial mode of the instruction: advance or retract"),
    Entry("steps/source", STR, (), "-", "who commanded the action: teleop, expert (the demonstrator), policy or real"),
    Entry("steps/human_takeover", "bool", (), "-", "the operator took control back at this step"),
    Entry("steps/rgb", "uint8", FRAME_SHAPE, "-", "tip-camera frame seen before the action, one chunk per frame",
          optional=True),
    Entry("steps/frame_latency_steps", "int8", (), "control steps", "age of that frame: 0 when it shows the pose "
          "the action was chosen at, 1 when it shows the pose one step earlier (the pipelined twin renders a "
          "step's frame while the physics computes the next); absent before format 1.3 (all 0)", optional=True),
    Entry("steps/label", "float64", (3,), "motor units", "the demonstrator's action from the state before the "
          "step, where another source drove (DAgger rounds), or under a changed demonstrator's retraction "
          "(`relabel --retraction`); training takes it as the target", optional=True),
    Entry("steps/label_other", "float64", (3,), "motor units", "the demonstrator's action from the same state under "
          "the other axial mode (the counterfactual instruction); from DAgger rounds or `endolift-twin relabel`",
          optional=True),
)

# one row per episode, written when it starts (its length follows from steps/)
EPISODES = (
    Entry("episodes/seed", "int64", (), "-", "seed given to Twin.reset (draws target and start pose)"),
    Entry("episodes/reset_options", STR, (), "JSON", "options given to Twin.reset"),
    Entry("episodes/kind", STR, (), "-", "forward, triggered_retraction, teleop or real"),
    Entry("episodes/target", "int32", (), "-", "index of the target region"),
    Entry("episodes/initial_state", "float64", ("S",), "SI, units", "twin state before the first step"),
    Entry("episodes/initial_tip_pos", "float64", (3,), "m", "camera position before the first step"),
    Entry("episodes/initial_tip_rest_pos", "float64", (3,), "m", "the same in the still lumen; written when the wall "
          "moves, like steps/tip_rest_pos", optional=True),
    Entry("episodes/start_wall_time", "float64", (), "s (Unix)", "when the episode began"),
)

EVENTS = (
    Entry("events/wall_time", "float64", (), "s (Unix)", "when it happened"),
    Entry("events/step", "int64", (), "-", "global index of the next step to be recorded"),
    Entry("events/episode_index", "int32", (), "-", "episode in progress (-1: none)"),
    Entry("events/kind", STR, (), "-", "one of teleop.sessions.events.LogKind"),
    Entry("events/data", STR, (), "JSON", "details (trigger value, new instruction, ...)"),
)

ALL = STEPS + EPISODES + EVENTS

# root attributes
ATTRS = {
    "format": "always 'endolift-twin-session'",
    "format_version": "'MAJOR.MINOR' of this schema",
    "app_version": "endolift-twin version that wrote the file",
    "created": "ISO 8601 UTC time the file was created",
    "origin": "'twin' or 'real'",
    "env_args": "JSON (robomimic): env_name, env_version, env_kwargs {phantom, twin config}",
    "phantom": "JSON: name, seed, params (or mesh, centerline, units for a custom lumen)",
    "twin_config": "JSON of twin.config.TwinConfig (every physical constant, units in the names)",
    "calibration": "JSON: mm_per_unit, deg_per_unit, max_step_units, action_scale",
    "control_hz": "control rate (Hz)",
    "state_names": "JSON list naming the entries of steps/state",
    "has_frames": "whether steps/rgb exists",
    "frame_compression": "HDF5 filter of steps/rgb (e.g. blosc-lz4-bitshuffle)",
    "complete": "written by finalize(); absent when the recording was interrupted",
    "num_steps": "steps recorded (written by finalize)",
    "num_episodes": "episodes recorded (written by finalize)",
    "retraction_labels_by": "JSON of the DemonstratorConfig whose retraction the labels are (`relabel "
                            "--retraction`); absent otherwise",
}

MASK_DOC = ("mask/train, mask/valid, mask/test: names ('episode_000003') of the episodes in each split "
            "(robomimic filter keys), written by finalize()")


def episode_name(index: int) -> str:
    return f"episode_{index:06d}"
