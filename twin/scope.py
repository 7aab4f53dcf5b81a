"""The endoscope as a PyBullet multibody.

Base: the feeding unit, fixed outside the entry, with one prismatic joint (the axial
drive M1/M2) whose carriage pushes the tube through friction rollers (a velocity motor
limited to the slip force). Tube: rigid capsule links joined by universal joints (two
revolute axes, x then y) with explicit linear springs towards straight and joint
friction, so the tube keeps its shape in free space and bends where the wall pushes it. Bending section: `bending_links` universal joints that share
the commanded up/down (x) and left/right (y) bend equally (constant curvature). A rigid
tip carries the camera.

Link frames: +z along the tube towards the tip, +x to the image right, +y to the image
bottom. A positive rotation about x turns +z towards -y, so a_ud > 0 bends the tip up
in the image; a positive rotation about y turns +z towards +x, so a_lr > 0 bends right."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from twin.quiet import pybullet as pb

from twin.config import ScopeConfig
from twin.errors import TwinError

# Bullet's collision groups (btBroadphaseProxy): DefaultFilter, a moving body's; StaticFilter,
# that of mass-0 bodies such as the walls
DYNAMIC, STATIC = 1, 2


@dataclass(frozen=True)
class ScopeLayout:
    n_passive: int
    feeder: int                      # joint index of the prismatic axial drive
    passive_joints: tuple[int, ...]  # revolute joints of the insertion tube
    bend_x: tuple[int, ...]          # up/down joints of the bending section
    bend_y: tuple[int, ...]          # left/right joints
    segment_links: tuple[int, ...]   # links with a collision capsule, proximal to distal
    tip_link: int
    tube_length_m: float             # carriage to tip face
    passive_start_m: tuple[float, ...]   # arc length from the carriage to each passive link


def rotation_to(direction: np.ndarray) -> np.ndarray:
    """A quaternion (xyzw) turning +z onto `direction`, keeping +y as close to world -z
    as possible, so that 'down' in the image is down on the bench."""
    z = direction / np.linalg.norm(direction)
    down = np.array([0.0, 0.0, -1.0])
    if abs(np.dot(z, down)) > 0.95:
        down = np.array([0.0, 1.0, 0.0])
    y = down - np.dot(down, z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    m = np.stack([x, y, z], 1)
    return quat_from_matrix(m)


def quat_from_matrix(m: np.ndarray) -> np.ndarray:
    t = np.trace(m)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2
        q = [0.0, 0.0, 0.0, 0.0]
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
        q[3] = (m[k, j] - m[j, k]) / s
    return np.array(q)


# PyBullet's createMultiBody keeps at most this many links and drops the rest without a
# word (measured: 88 links at 0.6 m of tube, and 127 for every tube from 1.0 m up); a
# body loaded from URDF keeps more (300 measured), but then getLinkState and
# getJointState fail on every link of it (146 links measured): one body, 127 links at most
MAX_LINKS = 127


def _passive_links(cfg: ScopeConfig, tube_length_m: float) -> int:
    L, Lb, Lt = cfg.passive_link_length_mm * 1e-3, cfg.bending_link_length_mm * 1e-3, cfg.tip_length_mm * 1e-3
    return max(1, math.ceil((tube_length_m - cfg.bending_links * Lb - Lt) / L))


def link_count(cfg: ScopeConfig, tube_length_m: float) -> int:
    """Links of the multibody: the feeder, two per segment (a universal joint), the tip."""
    return 2 + 2 * (_passive_links(cfg, tube_length_m) + cfg.bending_links)


def fit_links(cfg: ScopeConfig, tube_length_m: float) -> ScopeConfig:
    """`cfg`, or for a tube longer than one body holds at its link length (912 mm at the
    default 16 mm), the same tube in fewer, longer passive links: each as long as the count
    needs (in whole mm), with the tube's properties per length kept: bending stiffness
    EI = k L (k and the guide's k scale as 1/L), mass and joint friction per mm (as L), and
    the minimum bend radius L / limit (the joint limit as L). A tube that fits is built as
    it always was, link for link."""
    if link_count(cfg, tube_length_m) <= MAX_LINKS:
        return cfg
    n_passive = (MAX_LINKS - 2) // 2 - cfg.bending_links
    rest_mm = tube_length_m * 1e3 - cfg.bending_links * cfg.bending_link_length_mm - cfg.tip_length_mm
    length = float(math.ceil(rest_mm / n_passive))
    f = length / cfg.passive_link_length_mm
    return dataclasses.replace(
        cfg, passive_link_length_mm=length, passive_stiffness_nm_per_rad=cfg.passive_stiffness_nm_per_rad / f,
        guide_stiffness_nm_per_rad=cfg.guide_stiffness_nm_per_rad / f, link_mass_g=cfg.link_mass_g * f,
        passive_friction_nm=cfg.passive_friction_nm * f, passive_joint_limit_deg=cfg.passive_joint_limit_deg * f)


def check_reach(phantom, paths, reach_m: float) -> None:
    """Refuse, before driving, a lumen with a target beyond the scope's working length."""
    for k, (region, path) in enumerate(zip(phantom.targets, paths)):
        along = path.project(region.center)[0]
        if along > reach_m - 0.004:           # the carriage stops 4 mm short of the entry port
            raise TwinError(f"target {k} lies {along * 1e3:.0f} mm along the lumen from its entry, and the scope "
                            f"reaches {reach_m * 1e3:.0f} mm (--scope-length-mm; ScopeConfig.working_length_mm)")


def build_scope(client: int, cfg: ScopeConfig, base_pos: np.ndarray, base_quat: np.ndarray,
                tube_length_m: float) -> tuple[int, ScopeLayout]:
    """Create the multibody with enough passive links for `tube_length_m` of tube."""
    r = cfg.radius_m
    L, Lb, Lt = cfg.passive_link_length_mm * 1e-3, cfg.bending_link_length_mm * 1e-3, cfg.tip_length_mm * 1e-3
    n_passive = _passive_links(cfg, tube_length_m)

    def capsule(length):
        return pb.createCollisionShape(pb.GEOM_CAPSULE, radius=r, height=max(1e-4, length - 2 * r),
                                       collisionFramePosition=[0, 0, length / 2], physicsClientId=client)

    cap_p, cap_b, cap_t = capsule(L), capsule(Lb), capsule(Lt)
    m = cfg.link_mass_g * 1e-3
    masses, cols, pos, parents, types, axes, com = [], [], [], [], [], [], []

    def add(mass, col, offset, jtype, axis, com_z):
        masses.append(mass); cols.append(col); pos.append([0, 0, offset]); parents.append(len(masses) - 1)
        types.append(jtype); axes.append(axis); com.append([0, 0, com_z])
        return len(masses) - 1

    feeder = add(m, -1, 0.0, pb.JOINT_PRISMATIC, [0, 0, 1], 0.0)
    passive, bx, by, segs = [], [], [], []
    prev_len = 0.0
    for i in range(n_passive + cfg.bending_links):
        bending = i >= n_passive
        length = Lb if bending else L
        jx = add(0.05 * m, -1, prev_len, pb.JOINT_REVOLUTE, [1, 0, 0], 0.0)
        jy = add(m * length / L, cap_b if bending else cap_p, 0.0, pb.JOINT_REVOLUTE, [0, 1, 0], length / 2)
        (bx if bending else passive).append(jx)
        (by if bending else passive).append(jy)
        segs.append(jy)
        prev_len = length
    tip = add(0.5 * m, cap_t, prev_len, pb.JOINT_FIXED, [0, 0, 1], Lt / 2)
    segs.append(tip)
    body = pb.createMultiBody(
        baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=-1,
        basePosition=base_pos.tolist(), baseOrientation=base_quat.tolist(),
        linkMasses=masses, linkCollisionShapeIndices=cols, linkVisualShapeIndices=[-1] * len(masses),
        linkPositions=pos, linkOrientations=[[0, 0, 0, 1]] * len(masses),
        linkInertialFramePositions=com, linkInertialFrameOrientations=[[0, 0, 0, 1]] * len(masses),
        linkParentIndices=parents, linkJointTypes=types, linkJointAxis=axes, physicsClientId=client)
    # the links collide with the walls (static bodies) only:
    # PyBullet keeps a multibody's links from colliding with each other, but only after
    # their broadphase pairs are made, sorted and visited every substep (about 5 % of a
    # step); kept out of the pair cache, every contact and every step is bit for bit the same
    for j in segs:
        pb.setCollisionFilterGroupMask(body, j, collisionFilterGroup=DYNAMIC, collisionFilterMask=STATIC,
                                       physicsClientId=client)
    lim = math.radians(cfg.passive_joint_limit_deg)
    for j in passive:
        pb.changeDynamics(body, j, jointLowerLimit=-lim, jointUpperLimit=lim, physicsClientId=client)
    inertia = [cfg.link_inertia_kg_m2] * 3
    for j in range(len(masses)):
        pb.changeDynamics(body, j, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
        # a separate call: PyBullet drops localInertiaDiagonal when damping is set with it
        pb.changeDynamics(body, j, lateralFriction=1.0, localInertiaDiagonal=inertia, physicsClientId=client)
    layout = ScopeLayout(n_passive, feeder, tuple(passive), tuple(bx), tuple(by), tuple(segs), tip,
                         n_passive * L + cfg.bending_links * Lb + Lt, tuple(i * L for i in range(n_passive)))
    return body, layout


def segment_capsules(cfg: ScopeConfig, lay: ScopeLayout) -> tuple[tuple[float, float], ...]:
    """(radius, length) m of each segment's capsule, in `lay.segment_links` order: each
    spans z in [0, length] of its link frame."""
    lengths = ([cfg.passive_link_length_mm] * lay.n_passive + [cfg.bending_link_length_mm] * cfg.bending_links
               + [cfg.tip_length_mm])
    return tuple((cfg.radius_m, mm * 1e-3) for mm in lengths)


def segment_poses(client: int, body: int, lay: ScopeLayout) -> np.ndarray:
    """[S, 7]: world position and quaternion xyzw of each segment's link frame."""
    states = pb.getLinkStates(body, list(lay.segment_links), computeForwardKinematics=True, physicsClientId=client)
    return np.array([(*s[4], *s[5]) for s in states], np.float64).reshape(-1, 7)


def drive(client: int, body: int, lay: ScopeLayout, cfg: ScopeConfig, feed_speed_m_s: float,
          bend_ud_rad: float, bend_lr_rad: float) -> None:
    """Motor commands. The feeding unit's rollers impose a tube speed with at most the
    slip force (against more, the tube stays behind: roller slip); the bending joints
    take their constant-curvature share of each bend."""
    pb.setJointMotorControl2(body, lay.feeder, pb.VELOCITY_CONTROL, targetVelocity=feed_speed_m_s,
                             force=cfg.feeder_max_force_n, physicsClientId=client)
    n = len(lay.bend_x)
    pb.setJointMotorControlArray(body, list(lay.bend_x) + list(lay.bend_y), pb.POSITION_CONTROL,
                                 targetPositions=[bend_ud_rad / n] * n + [bend_lr_rad / n] * n,
                                 forces=[cfg.bending_joint_max_torque_nm] * (2 * n),
                                 positionGains=[cfg.bending_joint_gain] * (2 * n),
                                 velocityGains=[1.0] * (2 * n), physicsClientId=client)


def spring_torques(client: int, body: int, joints: list[int], stiffness: np.ndarray) -> None:
    """Passive tube joints: tau = -k q per joint, applied explicitly every substep."""
    states = pb.getJointStates(body, joints, physicsClientId=client)
    q = np.fromiter((s[0] for s in states), float, len(joints))
    pb.setJointMotorControlArray(body, joints, pb.TORQUE_CONTROL, forces=(-stiffness * q).tolist(),
                                 physicsClientId=client)


def joint_friction(client: int, body: int, joints: list[int], cfg: ScopeConfig) -> None:
    """The passive joints' motors act only as joint friction (implicit, stable)."""
    n = len(joints)
    pb.setJointMotorControlArray(body, joints, pb.VELOCITY_CONTROL, targetVelocities=[0.0] * n,
                                 forces=[cfg.passive_friction_nm] * n, physicsClientId=client)
