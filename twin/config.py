"""Every physical constant of the twin, in one place, with units.

Defaults describe a 5 mm flexible bronchoscope-class endoscope (the platform of the
paper drives one scope through colon, lung and stomach phantoms and a porcine
trachea). Internally the simulation works in SI units (m, rad, N, s); fields carry
their unit in the name so nothing is converted by guesswork.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field
from typing import Any

from twin.errors import TwinError


# working lengths of the clinical scopes for each kind of lumen, mm: an adult colonoscope
# (e.g. Olympus CF-HQ190L, 1330; the long ones 1680), a gastroscope (GIF-H190, 1030), a
# bronchoscope (BF-H190, 600); a user's lumen gets the colonoscope's
SCOPE_LENGTH_MM = {"colon": 1330.0, "stomach": 1030.0, "lung": 600.0}
USER_LUMEN_SCOPE_LENGTH_MM = 1330.0


def scope_length_mm(scope: "ScopeConfig", phantom_name: str) -> float:
    """The working length the twin gives the scope in the phantom named `phantom_name`."""
    if scope.working_length_mm is not None:
        return float(scope.working_length_mm)
    kind = next((k for k in SCOPE_LENGTH_MM if phantom_name.startswith(k)), None)
    return SCOPE_LENGTH_MM[kind] if kind else USER_LUMEN_SCOPE_LENGTH_MM


@dataclass(frozen=True)
class ScopeConfig:
    """Insertion tube, bending section and the four motors.

    Motors: M1/M2 are the paired axial friction rollers of the feeding unit (they turn in
    opposite senses, so M2 = -M1), M3 drives left/right bending, M4 up/down bending.
    An action `[a_fwd, a_ud, a_lr]` is a motor-unit increment per 20 Hz control step;
    `a_fwd < 0` advances (paper eq. sign convention).
    """

    outer_diameter_mm: float = 5.0          # insertion tube and bending section OD
    passive_link_length_mm: float = 16.0    # rigid links of the insertion tube
    bending_links: int = 8                  # links of the distal bending section
    bending_link_length_mm: float = 5.0     # 8 x 5 mm = 40 mm bending section
    tip_length_mm: float = 8.0              # rigid distal tip carrying camera and light
    # the insertion tube's working length: how far along the lumen the tip can reach (None:
    # the phantom kind's scope, `SCOPE_LENGTH_MM`); the twin builds only what the lumen needs
    working_length_mm: float | None = None
    link_mass_g: float = 2.0                # per passive link (tube ~0.125 g/mm)
    # Rotational inertia of every link, inflated ~1000x over a 2 g, 16 mm capsule: the
    # solver converges on a long chain only when neighbouring inertias are not tiny. The
    # tube then turns a little sluggishly, which at 20 Hz control is invisible.
    link_inertia_kg_m2: float = 4.0e-5
    # Passive joints inside the body: explicit linear springs towards straight, so the
    # insertion tube's bending stiffness is EI = k * link length (8e-4 N m^2 by default,
    # a flexible bronchoscope shaft). Dissipation is joint friction, solved implicitly
    # by PyBullet (explicit viscous damping is unstable on a long chain at this step).
    passive_stiffness_nm_per_rad: float = 0.05
    passive_friction_nm: float = 0.002
    passive_joint_limit_deg: float = 25.0   # per joint, per axis (minimum bend radius)
    # Outside the body the feeding unit's guide holds the shaft straight: 30x stiffer
    # joints, still springs, so a link leaving the body is straightened gently.
    guide_stiffness_nm_per_rad: float = 1.5    # the explicit-spring stability limit is ~2.5
    # Bending section: tendon-driven, each joint gets 1/bending_links of the command
    # (constant curvature).
    bending_joint_gain: float = 0.3
    bending_joint_max_torque_nm: float = 0.05
    bend_limit_ud_deg: float = 180.0        # +-, total over the bending section
    bend_limit_lr_deg: float = 160.0
    bend_limit_deg: float = 180.0           # the section's mechanical stop in any direction: |(ud, lr)|
    # Feeding unit.
    feeder_max_force_n: float = 2.5         # roller slip force: beyond it the tube stalls
    # Motor calibration and limits.
    mm_per_unit: float = 0.05               # axial travel per M1 unit
    deg_per_unit: float = 0.02              # total bend per M3/M4 unit
    max_step_units: tuple[float, float, float] = (60.0, 150.0, 150.0)  # |a| per step

    @property
    def radius_m(self) -> float:
        return self.outer_diameter_mm / 2000.0


@dataclass(frozen=True)
class WallConfig:
    """Tissue-like walls: compliant (Kelvin-Voigt) contact on the static lumen mesh.

    A push of F newtons settles at an indentation of F / stiffness metres; the damping
    keeps the wall from ringing. 3000 N/m gives 0.17 mm at 0.5 N, a silicone phantom
    wall on its support. The indentation must stay well below the tube radius even
    where a buckling shaft concentrates the push on one contact, or a link would pass
    the (single-surface) wall."""

    stiffness_n_per_m: float = 3000.0
    damping_n_s_per_m: float = 20.0
    friction: float = 0.15                  # lubricated mucosa


@dataclass(frozen=True)
class MotionConfig:
    """Physiological motion of the wall (`twin.motion`), off by default: recordings made
    without it replay unchanged. `kind`: "breathing" (the lung's respiratory cycle),
    "peristalsis" (contraction waves along the main path; in a stomach the antrum's,
    towards the pylorus), "all" (each phantom's own: a lung breathes, a colon or stomach
    contracts) or "none". The phase at a reset is drawn from the
    reset's seed; a session stores these settings and replays the same motion."""

    kind: str = "none"
    breaths_per_min: float = 15.0
    breathing_amplitude_mm: float = 10.0    # displacement at the farthest branch end at full inspiration
    breathing_dilation: float = 0.1         # airway calibre change at full inspiration (fraction)
    waves_per_min: float = 3.0              # colon segmental waves, gastric antral waves
    wave_length_mm: float = 80.0            # crest to crest along the path
    wave_contraction: float = 0.3           # share of the radius a crest closes
    antrum_fraction: float = 0.4            # stomach: the waves run over this last share of the path
    collision_tile_mm: float = 12.0         # the collision wall follows the motion in rigid pieces this size

    def __post_init__(self):
        if self.kind not in ("none", "breathing", "peristalsis", "all"):
            raise TwinError(f"motion must be none, breathing, peristalsis or all, got {self.kind!r}")

    @property
    def on(self) -> bool:
        return self.kind != "none"


@dataclass(frozen=True)
class TissueConfig:
    """What the camera sees of the wall's compliance (`twin.tissue`): with `visible_dent`,
    where the scope sinks into the wall the drawn wall yields by the same indentation, over
    a patch of radius `dent_radius_mm` with a smooth falloff. The radius is about twice the
    5 mm scope's diameter: an elastic membrane pressed by a rounded tip tents over a few tip
    widths. Off by default until the shipped policies are measured with it (issue 36)."""

    visible_dent: bool = False
    dent_radius_mm: float = 10.0
    tile_mm: float = 16.0                   # PyBullet's renderer redraws the wall in tiles this size
    motion: MotionConfig = field(default_factory=MotionConfig)

    @classmethod
    def before_dents(cls) -> "TissueConfig":
        """Sessions recorded before the wall could yield visibly: their frames show a rigid wall."""
        return cls(visible_dent=False)


@dataclass(frozen=True)
class CameraConfig:
    """Tip camera and tip light. The light is a point source at the lens: irradiance
    falls off as 1/r^2, so the far lumen is dark and the near wall bright."""

    width_px: int = 480
    height_px: int = 480
    fov_deg: float = 120.0                  # wide-angle endoscope optics
    near_mm: float = 1.0
    far_mm: float = 400.0
    light_power: float = 1.0e-4             # irradiance 1.0 at sqrt(power) m = 10 mm
    ambient: float = 0.015                  # scattered light, fraction of full scale
    specular: float = 0.35                  # wet-mucosa highlight strength
    shininess: float = 40.0
    gamma: float = 2.2
    exposure: float = 2.5                   # knee of the display curve (higher = softer)
    normal_smoothing_px: float = 2.0        # blur of the depth derivatives behind the shading, px at 480 px
                                            # wide (scaled with the width, so a smaller frame looks the same)
    distortion_k1: float = 0.0              # barrel distortion (e.g. -0.25); 0 = pinhole
    policy_size_px: int = 224               # the policy input is a resize of the frame
    # the frame's age in control steps. 0: each step returns the frame of its own pose,
    # rendered after the physics (exact, the default). 1 (pipelined): a render process
    # rasterises the pose of step t while the physics computes step t + 1, so each step
    # returns the frame of the step before, as a real endoscope's video arrives late.
    frame_latency_steps: int = 0
    # the rasteriser: "pybullet" (PyBullet's EGL plugin, TinyRenderer where EGL is missing;
    # what every recording so far was made with) or "gl" (`twin.gl_renderer`: the same
    # textured lumen through OpenGL directly, without the plugin's fixed cost per frame)
    renderer: str = "pybullet"

    def __post_init__(self):
        if self.renderer not in ("pybullet", "gl"):
            raise ValueError(f"renderer must be 'pybullet' or 'gl', got {self.renderer!r}")
        if self.frame_latency_steps not in (0, 1):
            raise ValueError(f"frame_latency_steps must be 0 (synchronous) or 1 (pipelined), "
                             f"got {self.frame_latency_steps}")


@dataclass(frozen=True)
class PhysicsConfig:
    control_hz: float = 20.0
    # 160 Hz physics: 0.375 mm per substep at top speed; fewer substeps fling the tube unless
    # the guide's explicit springs are softened, and then the twin changes (docs/experiments.md)
    substeps: int = 8
    solver_iterations: int = 10

    @property
    def dt(self) -> float:
        return 1.0 / (self.control_hz * self.substeps)


@dataclass(frozen=True)
class TaskConfig:
    """Task checks (paper closed-loop protocol)."""

    stuck_window_steps: int = 40            # 2 s
    stuck_min_progress_mm: float = 2.0      # path progress needed in that window
    stuck_min_command_units: float = 200.0  # axial command issued in that window
    axial_deadband_units: float = 2.0       # |a_fwd| below this is a hold


@dataclass(frozen=True)
class TwinConfig:
    scope: ScopeConfig = field(default_factory=ScopeConfig)
    wall: WallConfig = field(default_factory=WallConfig)
    tissue: TissueConfig = field(default_factory=TissueConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    task: TaskConfig = field(default_factory=TaskConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TwinConfig":
        if "tissue" not in d:           # a session from before the wall yielded visibly replays as recorded
            d = {**d, "tissue": dataclasses.asdict(TissueConfig.before_dents())}
        return from_locked_dict(cls, d)


@dataclass(frozen=True)
class RenderMode:
    """How the tip camera's frames are made, what the wall does and how long the scope is,
    chosen per run (`--pipelined`, `--renderer`, `--yielding-wall`, `--motion`,
    `--scope-length-mm`); see `CameraConfig`, `TissueConfig`, `MotionConfig` and
    `ScopeConfig`. A session stores the result in its twin configuration."""

    frame_latency_steps: int = 0            # 1: pipelined, frames one control step late
    renderer: str = "pybullet"              # or "gl"
    visible_dent: bool = False              # the drawn wall yields where the scope presses it
    motion: str = "none"                    # MotionConfig.kind: breathing, peristalsis, all
    scope_length_mm: float | None = None    # ScopeConfig.working_length_mm (--scope-length-mm); None: cfg's

    def applied(self, cfg: TwinConfig) -> TwinConfig:
        camera = dataclasses.replace(cfg.camera, frame_latency_steps=self.frame_latency_steps, renderer=self.renderer)
        motion = dataclasses.replace(cfg.tissue.motion, kind=self.motion)
        tissue = dataclasses.replace(cfg.tissue, visible_dent=self.visible_dent, motion=motion)
        scope = cfg.scope if self.scope_length_mm is None else dataclasses.replace(
            cfg.scope, working_length_mm=float(self.scope_length_mm))
        return dataclasses.replace(cfg, camera=camera, tissue=tissue, scope=scope)


def with_wall(cfg: TwinConfig, motion: str = "none", yielding: bool = False) -> TwinConfig:
    """`cfg` with its wall moving under `motion` and drawn yielding under the scope with
    `yielding`, both drawn by the gl renderer (the one that can draw a moving wall, and
    whose yielding wall neither slows the frame threefold nor grows); its frame timing kept."""
    if motion == "none" and not yielding:
        return cfg
    return RenderMode(cfg.camera.frame_latency_steps, "gl", yielding, motion).applied(cfg)


# the frames of the loops that run on the wall clock (teleop, the hand-off demo): the
# physics of a step overlaps the previous frame's rasterisation, which a recording or a
# planner beside them would otherwise push past the 50 ms step
REALTIME_RENDER = RenderMode(frame_latency_steps=1, renderer="gl")
# the frames of headless recording: the gl renderer, the same frames as PyBullet's to a few
# hundredths of a grey level for half its CPU (`bench record --episodes`); synchronous, as
# the closed loop and DAgger see them (pipelining only helps with a core to spare, and
# record's workers already take both)
RECORD_RENDER = RenderMode(renderer="gl")
# the frames of a real session's replay (`compare`): gl, pipelined, since the replay runs
# beside the process that scores it and its render process shares that core (the
# five-minute session, runs interleaved: the replay 188 and 155 s, synchronously 204 and
# 206); the search's twins draw at 120 px, synchronously (`teleop.real.search`)
COMPARE_RENDER = RenderMode(frame_latency_steps=1, renderer="gl")


def from_locked_dict(klass, values: dict[str, Any]):
    """A (nested) frozen dataclass from its `asdict` form. Keys are locked: a misspelled
    one is an error, not a silently ignored option; lists become tuples again."""
    hints = typing.get_type_hints(klass)
    names = {f.name for f in dataclasses.fields(klass)}
    unknown = set(values) - names
    if unknown:
        raise ValueError(f"unknown {klass.__name__} keys: {sorted(unknown)}")
    kwargs = {}
    for k, v in values.items():
        if dataclasses.is_dataclass(hints[k]) and isinstance(v, dict):
            v = from_locked_dict(hints[k], v)
        kwargs[k] = tuple(v) if isinstance(v, list) else v
    return klass(**kwargs)


# the demonstrator's two steering styles (twin.demonstrator)
LUMEN, CENTERLINE = "lumen", "centerline"


@dataclass(frozen=True)
class DemonstratorConfig:
    steering: str = LUMEN             # LUMEN or CENTERLINE (see the module docstring)
    advance_units: float = 50.0       # |a_fwd| per step when aligned (2.5 mm/step)
    retract_units: float = 50.0
    steer_gain: float = 0.45          # centerline: fraction of the aiming error corrected per step
    lookahead_min_mm: float = 12.0
    lookahead_radius_factor: float = 1.0
    slow_angle_deg: float = 35.0      # centerline: beyond this misalignment the advance slows down
    backoff_steps: int = 12
    backoff_units: float = 40.0
    stuck_steps: int = 25
    stuck_progress_mm: float = 2.0
    max_bend_deg: float = 100.0       # the demonstrator never asks for more (no retroflexion)
    loop_slack_mm: float = 45.0       # inserted tube minus tip travel that counts as a loop
    loop_reduced_mm: float = 15.0     # pull back until the slack is this small
    retract_max_bend_deg: float = 40.0  # centerline: a strongly bent tip hooks on folds when pulled
    contact_backoff_n: float = 2.0    # tip pressing harder than this: ease off (0.6 until issue 37: at colon
                                      # phantom 3's flexure the tip eased off, relaxed and lost the opening)
    # lumen steering
    lumen_gain: float = 0.15          # fraction of the angle to the opening corrected per step
    max_rate_deg: float = 2.0         # bend change per step and axis (the motors allow 3)
    align_slow_deg: float = 25.0      # the advance slows beyond this angle to the opening ...
    align_stop_deg: float = 70.0      # ... down to a crawl here (12 and 50 until issue 37: twice the steps)
    relax_rate: float = 0.1           # forward back-off of a hooked tip: fraction of the bend released per step
    hooked_mm: float = 0.3            # pulling back, the shaft moving less than this per step: the tip is hooked
    straighten_rate: float = 0.05     # retraction: fraction of the bend released per step ...
    straighten_max_deg: float = 2.0   # ... at most this much per step and axis (2.5 deg is 125 units, 0.83 of the
                                      # bend scale: a tie with the pull's 50 of 60, which the policy's samples
                                      # straddled, so its straightening counted as bending activity)
    retract_bent_deg: float = 30.0    # retraction: above this bend pull back slower, straightening first ...
    retract_min_speed: float = 1.0    # ... down to this share of retract_units (1: never slower; the first
                                      # lumen demonstrator slowed to 0.3, so straightening outweighed the pull)
    recentre_deg: float = 20.0        # retraction: re-centre only when the opening is this far off axis
    dead_end_margin_mm: float = 10.0  # no opening in view, the route ending within the view's reach plus this
    aim_memory: float = 0.3           # weight of the opening followed a step ago against the route's
    report_gap_steps: int = 10        # a condition off for this long is reported again when it returns

    def __post_init__(self):
        if self.steering not in (LUMEN, CENTERLINE):
            raise TwinError(f"steering must be {LUMEN!r} or {CENTERLINE!r}, got {self.steering!r}")
        if self.straighten_max_deg <= 0.0:
            raise TwinError(f"--straighten-max-deg must be > 0, got {self.straighten_max_deg}")
        if not 0.0 < self.retract_min_speed <= 1.0:
            raise TwinError(f"--retract-min-speed must be in (0, 1], got {self.retract_min_speed}")
