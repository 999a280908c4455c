"""Find a quadruped's legs in any MuJoCo model: a floating base, four chains of three actuated hinge
joints below it, and at the end of each chain the foot (the colliding sphere farthest from the knee).
Nothing is read from names, so a file that names its joints or feet differently loads the same way;
what is missing is named in a one-line `RobotModelError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from robots.exceptions import RobotModelError

LEG_NAMES: tuple[str, ...] = ("LF", "RF", "LH", "RH")
JOINTS_PER_LEG = 3
_SIGNS = {"LF": (1, 1), "RF": (1, -1), "LH": (-1, 1), "RH": (-1, -1)}  # (x, y) of the hip


@dataclass(frozen=True)
class Leg:
    """One leg: its MuJoCo joints from hip to knee, their actuators, and the foot sphere
    (`foot_geom_id` on body `foot_body_id`, centre `foot_pos_in_body_m` in that body's frame)."""

    name: str
    joint_ids: tuple[int, int, int]
    actuator_ids: tuple[int, int, int]
    foot_body_id: int
    foot_geom_id: int
    foot_radius_m: float
    foot_pos_in_body_m: tuple[float, float, float]


def _collides(mj_model: mujoco.MjModel, geom: int) -> bool:
    return bool(mj_model.geom_contype[geom] or mj_model.geom_conaffinity[geom])


def _ancestors(mj_model: mujoco.MjModel, body: int) -> list[int]:
    """body, its parent, ..., up to (without) the world."""
    out = []
    while body > 0:
        out.append(body)
        body = int(mj_model.body_parentid[body])
    return out


def floating_base(mj_model: mujoco.MjModel, path: Path) -> int:
    """The body of the model's one free joint, which must be the first joint.

    Raises:
        RobotModelError: no free joint first (no floating base), or more than one.
    """
    free = [j for j in range(mj_model.njnt) if mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if not free or free[0] != 0:
        raise RobotModelError(f"{path}: no floating base: the robot's root body needs a free joint "
                              "(<freejoint/>), as the first joint of the file")
    if len(free) > 1:
        raise RobotModelError(f"{path}: {len(free)} free joints; a quadruped has one (its base)")
    return int(mj_model.jnt_bodyid[0])


def find_legs(mj_model: mujoco.MjModel, path: Path) -> tuple[Leg, ...]:
    """The four legs in the order LF, RF, LH, RH (the hip's side in the base frame at qpos0).

    Raises:
        RobotModelError: naming what is missing: a floating base, four 3-joint legs, a joint's
            actuator (or one that is not a torque motor), a foot.
    """
    base = floating_base(mj_model, path)
    joints = list(range(1, mj_model.njnt))
    for j in joints:
        if mj_model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            kind = mujoco.mjtJoint(mj_model.jnt_type[j]).name.removeprefix("mjJNT_").lower()
            raise RobotModelError(f"{path}: joint {mj_model.joint(j).name!r} is a {kind} joint; "
                                  "legs are chains of hinge joints")
    chains: dict[int, list[int]] = {}
    for j in joints:
        lineage = _ancestors(mj_model, int(mj_model.jnt_bodyid[j]))
        if base not in lineage:
            raise RobotModelError(f"{path}: joint {mj_model.joint(j).name!r} is not below the "
                                  f"floating base {mj_model.body(base).name!r}")
        root = lineage[lineage.index(base) - 1]  # the base's child this joint hangs from
        chains.setdefault(root, []).append(j)
    if len(chains) != len(LEG_NAMES):
        raise RobotModelError(
            f"{path}: found {len(chains)} leg(s) below the base "
            f"({', '.join(repr(mj_model.body(r).name) for r in chains) or 'none'}); "
            f"a quadruped needs {len(LEG_NAMES)}")
    data = mujoco.MjData(mj_model)
    mujoco.mj_kinematics(mj_model, data)
    base_rot = data.xmat[base].reshape(3, 3)
    legs: dict[str, Leg] = {}
    for root, chain in chains.items():
        leg = _leg(mj_model, data, path, root, chain, base, base_rot)
        if leg.name in legs:
            raise RobotModelError(f"{path}: two legs on the {leg.name} corner (hips at the same "
                                  "side of the base's x and y axes); a quadruped has one per corner")
        legs[leg.name] = leg
    return tuple(legs[name] for name in LEG_NAMES)


def _leg(mj_model: mujoco.MjModel, data: mujoco.MjData, path: Path, root: int, chain: list[int],
         base: int, base_rot: np.ndarray) -> Leg:
    root_name = mj_model.body(root).name
    chain = sorted(chain, key=lambda j: len(_ancestors(mj_model, int(mj_model.jnt_bodyid[j]))))
    if len(chain) != JOINTS_PER_LEG:
        raise RobotModelError(f"{path}: the leg from body {root_name!r} has {len(chain)} joint(s) "
                              f"({[mj_model.joint(j).name for j in chain]}); each leg needs "
                              f"{JOINTS_PER_LEG} (hip, thigh, knee)")
    bodies = [int(mj_model.jnt_bodyid[j]) for j in chain]
    for upper, lower in zip(bodies, bodies[1:]):
        if upper == lower or upper not in _ancestors(mj_model, lower):
            raise RobotModelError(f"{path}: the joints of the leg from body {root_name!r} do not "
                                  "form one chain (one joint per body, each below the previous)")
    actuators = []
    for j in chain:
        found = [a for a in range(mj_model.nu)
                 if mj_model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT
                 and mj_model.actuator_trnid[a, 0] == j]
        if not found:
            raise RobotModelError(f"{path}: joint {mj_model.joint(j).name!r} has no actuator "
                                  "(every leg joint needs a torque motor)")
        a = found[0]
        if (mj_model.actuator_gaintype[a] != mujoco.mjtGain.mjGAIN_FIXED
                or mj_model.actuator_biastype[a] != mujoco.mjtBias.mjBIAS_NONE
                or mj_model.actuator_dyntype[a] != mujoco.mjtDyn.mjDYN_NONE):
            raise RobotModelError(f"{path}: actuator {mj_model.actuator(a).name!r} of joint "
                                  f"{mj_model.joint(j).name!r} is not a torque motor (<motor>)")
        actuators.append(a)
    knee_body = bodies[-1]
    below = [b for b in range(mj_model.nbody) if knee_body in _ancestors(mj_model, b)]
    spheres = [g for g in range(mj_model.ngeom)
               if mj_model.geom_bodyid[g] in below and _collides(mj_model, g)
               and mj_model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE]
    joint_names = [mj_model.joint(j).name for j in chain]
    if not spheres:
        raise RobotModelError(f"{path}: the leg with joints {joint_names} has no foot: no "
                              f"colliding sphere geom on body {mj_model.body(knee_body).name!r} "
                              "or below it")
    knee_anchor = data.xanchor[chain[-1]]
    foot = max(spheres, key=lambda g: float(np.linalg.norm(data.geom_xpos[g] - knee_anchor)))
    hip = base_rot.T @ (data.xanchor[chain[0]] - data.xpos[base])
    name = next(n for n, (sx, sy) in _SIGNS.items()
                if np.sign(hip[0]) == sx and np.sign(hip[1]) == sy) if hip[0] and hip[1] else None
    if name is None:
        raise RobotModelError(f"{path}: the hip joint {joint_names[0]!r} sits on the base's "
                              f"{'x' if not hip[0] else 'y'} axis; legs need a front/hind and "
                              "left/right side")
    foot_body = int(mj_model.geom_bodyid[foot])
    pos_in_body = mj_model.geom_pos[foot]  # the geom's position in its body's frame
    return Leg(name=name, joint_ids=tuple(chain), actuator_ids=tuple(actuators),
               foot_body_id=foot_body, foot_geom_id=int(foot),
               foot_radius_m=float(mj_model.geom_size[foot, 0]),
               foot_pos_in_body_m=tuple(float(v) for v in pos_in_body))


def leg_length_m(mj_model: mujoco.MjModel, leg: Leg) -> float:
    """Thigh plus shank length in the leg's sagittal plane (perpendicular to the knee axis):
    thigh-joint axis to knee axis, knee axis to the foot-sphere centre, at qpos0."""
    data = mujoco.MjData(mj_model)
    mujoco.mj_kinematics(mj_model, data)
    _, thigh, knee = leg.joint_ids
    axis = data.xaxis[knee] / np.linalg.norm(data.xaxis[knee])
    foot = data.geom_xpos[leg.foot_geom_id]

    def in_plane(v: np.ndarray) -> float:
        return float(np.linalg.norm(v - (v @ axis) * axis))

    return in_plane(data.xanchor[knee] - data.xanchor[thigh]) + in_plane(foot - data.xanchor[knee])
