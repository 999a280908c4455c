"""Load one MJCF into MuJoCo and Pinocchio and return both with the maps between them.

Any file with a floating base and four 3-joint legs loads (`robots.legs` finds them, whatever
their names). What the controller needs and a file may lack is added to the in-memory models, never
to the file: a site at each foot-sphere centre (MuJoCo) with its frame (Pinocchio), and the
"standing" keyframe (`robots.standing`). `robot_spec(robot)` gives the same additions to a scene.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from robots.exceptions import RobotFileError, RobotModelError, RobotModelMismatchError
from robots.legs import LEG_NAMES, Leg, find_legs, leg_length_m
from robots.registry import BUILTIN_ROBOTS, DEFAULT_MJCF_PATH, resolve_robot  # noqa: F401
from robots.standing import STANDING_KEYFRAME, standing_qpos

FOOT_SITE_NAMES: tuple[str, ...] = tuple(f"{leg}_FOOT" for leg in LEG_NAMES)
MASS_TOLERANCE_KG = 1e-9
_COMMENT = re.compile(r"<!--.*?-->", re.DOTALL)
_INCLUDE = re.compile(r"<include\b")

__all__ = ["DEFAULT_MJCF_PATH", "FOOT_SITE_NAMES", "LEG_NAMES", "BUILTIN_ROBOTS", "Robot",
           "SpecAdditions", "load_robot", "robot_spec"]


@dataclass(frozen=True)
class SpecAdditions:
    """What the loader adds to the file's model: foot sites (body name, site name, position in
    the body) and the standing keyframe's qpos (None: the file has one)."""

    foot_sites: tuple[tuple[str, str, tuple[float, float, float]], ...] = ()
    standing_qpos: tuple[float, ...] | None = None

    @property
    def empty(self) -> bool:
        return not self.foot_sites and self.standing_qpos is None


@dataclass(frozen=True)
class Robot:
    """Both libraries' models of one file (Pinocchio's with a FreeFlyer root and the foot sites
    as OP_FRAMEs), with index maps: joint i (of `joint_names`, legs LF, RF, LH, RH, each hip to
    knee) sits at `mj_qpos_index[i]` / `mj_qvel_index[i]` in MuJoCo's qpos / qvel and
    `pin_q_index[i]` / `pin_v_index[i]` in Pinocchio's q / v, and is driven by actuator
    `actuator_for_joint[i]` (joint ranges: +-inf where the file leaves a joint unlimited); the
    feet (LF, RF, LH, RH) are MuJoCo sites `foot_site_ids` and Pinocchio frames `foot_frame_ids`;
    `legs` says what `robots.legs` found; `name` is the built-in name or the file's stem."""

    path: Path
    mj_model: mujoco.MjModel
    pin_model: pin.Model
    joint_names: tuple[str, ...]
    mj_qpos_index: np.ndarray
    mj_qvel_index: np.ndarray
    pin_q_index: np.ndarray
    pin_v_index: np.ndarray
    actuator_for_joint: np.ndarray
    foot_site_ids: tuple[int, ...]
    foot_frame_ids: tuple[int, ...]
    total_mass_kg: float
    joint_lower_rad: np.ndarray
    joint_upper_rad: np.ndarray
    name: str = "anymal_like"
    legs: tuple[Leg, ...] = ()
    additions: SpecAdditions = SpecAdditions()

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_feet(self) -> int:
        return len(self.foot_site_ids)

    @property
    def foot_radius_m(self) -> float:
        """The largest foot-sphere radius (all four are equal on every built-in robot)."""
        return max(leg.foot_radius_m for leg in self.legs)

    @property
    def leg_lengths_m(self) -> tuple[float, ...]:
        """Per leg (LF, RF, LH, RH): thigh plus shank in the sagittal plane (`robots.legs`)."""
        return tuple(leg_length_m(self.mj_model, leg) for leg in self.legs)

    @property
    def torque_limits_nm(self) -> np.ndarray:
        """Per joint: the actuator's torque limit (the smaller of ctrlrange's magnitudes times the
        gear, inf where the actuator is unlimited)."""
        m = self.mj_model
        out = np.full(self.n_joints, np.inf)
        for i, a in enumerate(self.actuator_for_joint):
            if m.actuator_ctrllimited[a]:
                out[i] = float(np.min(np.abs(m.actuator_ctrlrange[a]))) * abs(m.actuator_gear[a, 0])
        return out

    def keyframe_qpos(self, name: str) -> np.ndarray:
        """MuJoCo qpos of a named keyframe ("standing", "ocs2_nominal")."""
        key_id = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_KEY, name)
        if key_id < 0:
            names = [self.mj_model.key(i).name for i in range(self.mj_model.nkey)]
            raise RobotModelError(f"{self.path}: no keyframe named {name!r} (has {names})")
        return self.mj_model.key_qpos[key_id].copy()


def robot_spec(robot: Robot) -> mujoco.MjSpec:
    """The robot file as an MjSpec with the loader's additions (for a scene built around it)."""
    return _spec_with(robot.path, robot.additions)


def _spec_with(path: Path, additions: SpecAdditions) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(path))
    for body, site, pos in additions.foot_sites:
        spec.body(body).add_site(name=site, pos=list(pos), size=[0.01, 0.01, 0.01])
    if additions.standing_qpos is not None:
        spec.add_key(name=STANDING_KEYFRAME, qpos=list(additions.standing_qpos))
    return spec


def _additions(mj_model: mujoco.MjModel, legs: tuple[Leg, ...], path: Path) -> SpecAdditions:
    sites = []
    for leg, site in zip(legs, FOOT_SITE_NAMES):
        sid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, site)
        if sid >= 0:
            continue  # the file's own foot site (ours: at the foot-sphere centre)
        body = mj_model.body(leg.foot_body_id).name
        if not body:
            raise RobotModelError(f"{path}: the body of leg {leg.name}'s foot has no name; name "
                                  "it, or add a site {site!r} at the foot centre")
        sites.append((body, site, leg.foot_pos_in_body_m))
    qpos = None
    if mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_KEY, STANDING_KEYFRAME) < 0:
        qpos = tuple(float(v) for v in standing_qpos(mj_model, legs, path))
    return SpecAdditions(foot_sites=tuple(sites), standing_qpos=qpos)


def _add_foot_frames(pin_model: pin.Model, additions: SpecAdditions, path: Path) -> None:
    """An OP_FRAME per added foot site, on the frame Pinocchio made of the site's body."""
    for body, site, pos in additions.foot_sites:
        if not pin_model.existFrame(body):
            raise RobotModelMismatchError(f"{path}: Pinocchio has no frame for body {body!r} "
                                          f"(to hang the foot frame {site!r} on)")
        parent_id = pin_model.getFrameId(body)
        parent = pin_model.frames[parent_id]
        placement = parent.placement * pin.SE3(np.eye(3), np.asarray(pos, dtype=float))
        pin_model.addFrame(pin.Frame(site, parent.parentJoint, parent_id, placement,
                                     pin.FrameType.OP_FRAME))


def load_robot(path: str | Path = DEFAULT_MJCF_PATH) -> Robot:
    """Read the MJCF (a file, or a built-in robot's name: `robots.registry`) with both libraries,
    find the legs and check the libraries agree on what matters.

    Raises:
        RobotFileError: the file is missing or MuJoCo / Pinocchio cannot parse it.
        RobotModelError: the model is not a quadruped the controller can drive (names what is
            missing: a floating base, four 3-joint legs, an actuator, a foot).
        RobotModelMismatchError: foot sites, joints or masses differ between the libraries.
    """
    name, path = resolve_robot(path)
    if _INCLUDE.search(_COMMENT.sub("", path.read_text(errors="replace"))):
        raise RobotFileError(
            f"{path}: uses <include>, which Pinocchio's MJCF parser skips silently; keep the robot "
            "file self-contained (add scene extras on the MuJoCo side)")
    try:
        mj_model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        raise RobotFileError(f"{path}: MuJoCo cannot parse the MJCF: {exc}") from exc
    legs = find_legs(mj_model, path)
    additions = _additions(mj_model, legs, path)
    if not additions.empty:
        mj_model = _spec_with(path, additions).compile()
    try:
        pin_model = pin.buildModelFromMJCF(str(path))
    except Exception as exc:  # pinocchio raises bare RuntimeError/ValueError from C++
        raise RobotFileError(f"{path}: Pinocchio cannot parse the MJCF: {exc}") from exc
    _add_foot_frames(pin_model, additions, path)

    if pin_model.nv != mj_model.nv or pin_model.nq != mj_model.nq:
        raise RobotModelMismatchError(
            f"{path}: MuJoCo has nq={mj_model.nq}, nv={mj_model.nv}; "
            f"Pinocchio has nq={pin_model.nq}, nv={pin_model.nv}"
        )

    leg_joints = [j for leg in legs for j in leg.joint_ids]
    joint_names = tuple(mj_model.joint(j).name for j in leg_joints)
    mj_qpos_index = np.array([mj_model.jnt_qposadr[j] for j in leg_joints])
    mj_qvel_index = np.array([mj_model.jnt_dofadr[j] for j in leg_joints])
    pin_q_index, pin_v_index = [], []
    for jname in joint_names:
        if not pin_model.existJointName(jname):
            raise RobotModelMismatchError(f"{path}: Pinocchio has no joint {jname!r}")
        jid = pin_model.getJointId(jname)
        pin_q_index.append(pin_model.idx_qs[jid])
        pin_v_index.append(pin_model.idx_vs[jid])
    actuator_for_joint = np.array([a for leg in legs for a in leg.actuator_ids])

    foot_site_ids, foot_frame_ids = [], []
    for site in FOOT_SITE_NAMES:
        sid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, site)
        if not pin_model.existFrame(site):
            raise RobotModelMismatchError(f"{path}: Pinocchio has no frame for foot site {site!r}")
        foot_site_ids.append(sid)
        foot_frame_ids.append(pin_model.getFrameId(site))

    mass_mj = float(np.sum(mj_model.body_mass))
    mass_pin = float(sum(inertia.mass for inertia in pin_model.inertias))
    if abs(mass_mj - mass_pin) > MASS_TOLERANCE_KG:
        raise RobotModelMismatchError(
            f"{path}: total mass differs: MuJoCo {mass_mj:.9f} kg, Pinocchio {mass_pin:.9f} kg "
            "(give every body an explicit <inertial>)"
        )

    _check_bodies_and_kinematics(path, mj_model, pin_model, foot_site_ids, foot_frame_ids)

    return Robot(
        path=path,
        mj_model=mj_model,
        pin_model=pin_model,
        joint_names=joint_names,
        mj_qpos_index=mj_qpos_index,
        mj_qvel_index=mj_qvel_index,
        pin_q_index=np.array(pin_q_index),
        pin_v_index=np.array(pin_v_index),
        actuator_for_joint=actuator_for_joint,
        foot_site_ids=tuple(int(i) for i in foot_site_ids),
        foot_frame_ids=tuple(int(i) for i in foot_frame_ids),
        total_mass_kg=mass_mj,
        joint_lower_rad=np.array([mj_model.jnt_range[j, 0] if mj_model.jnt_limited[j] else -np.inf
                                  for j in leg_joints]),
        joint_upper_rad=np.array([mj_model.jnt_range[j, 1] if mj_model.jnt_limited[j] else np.inf
                                  for j in leg_joints]),
        name=name,
        legs=legs,
        additions=additions,
    )


KINEMATICS_TOLERANCE_M = 1e-9


def _check_bodies_and_kinematics(path: Path, mj_model: mujoco.MjModel, pin_model: pin.Model,
                                 foot_site_ids: list[int], foot_frame_ids: list[int]) -> None:
    """Per-body masses, joint ranges and foot positions at a keyframe (or q = 0) must agree:
    attributes one library honours and the other ignores (joint `ref`, geoms without
    inertials) show up here."""
    # Pinocchio merges a body without a joint (a foot) into its parent's joint: compare sums
    rigid_mass = mj_model.body_mass.copy()
    for body in range(mj_model.nbody - 1, 0, -1):
        if mj_model.body_jntadr[body] < 0:
            rigid_mass[mj_model.body_parentid[body]] += rigid_mass[body]
    for body in range(1, mj_model.nbody):
        name = mj_model.body(body).name
        jnt = mj_model.body_jntadr[body]
        if jnt < 0 or not pin_model.existJointName(mj_model.joint(jnt).name):
            continue
        pin_mass = pin_model.inertias[pin_model.getJointId(mj_model.joint(jnt).name)].mass
        if abs(pin_mass - rigid_mass[body]) > MASS_TOLERANCE_KG:
            raise RobotModelMismatchError(
                f"{path}: body {name!r} weighs {rigid_mass[body]:.9f} kg in MuJoCo and "
                f"{pin_mass:.9f} kg in Pinocchio (give every body an explicit <inertial>)")
    for j in range(1, mj_model.njnt):
        name = mj_model.joint(j).name
        if not mj_model.jnt_limited[j] or not pin_model.existJointName(name):
            continue
        iq = pin_model.idx_qs[pin_model.getJointId(name)]
        pin_range = (pin_model.lowerPositionLimit[iq], pin_model.upperPositionLimit[iq])
        if np.max(np.abs(np.array(pin_range) - mj_model.jnt_range[j])) > MASS_TOLERANCE_KG:
            raise RobotModelMismatchError(
                f"{path}: joint {name!r} has range {tuple(mj_model.jnt_range[j])} in MuJoCo and "
                f"{pin_range} in Pinocchio (a joint `ref`?)")
    data = mujoco.MjData(mj_model)
    if mj_model.nkey:
        data.qpos[:] = mj_model.key_qpos[0]
    mujoco.mj_kinematics(mj_model, data)
    q = data.qpos.copy()
    q[3:7] = q[[4, 5, 6, 3]]  # wxyz -> xyzw
    pin_data = pin_model.createData()
    pin.framesForwardKinematics(pin_model, pin_data, q)
    for sid, fid in zip(foot_site_ids, foot_frame_ids):
        gap = float(np.max(np.abs(pin_data.oMf[fid].translation - data.site_xpos[sid])))
        if gap > KINEMATICS_TOLERANCE_M:
            raise RobotModelMismatchError(
                f"{path}: foot site {mj_model.site(sid).name!r} is {gap:.3g} m apart between MuJoCo "
                "and Pinocchio at the same configuration (an attribute one library ignores, e.g. "
                "a joint `ref`?)")
