"""What the simulator measures at the feet: contact forces from MuJoCo's contact list."""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

CONTACT_FORCE_THRESHOLD_N = 1.0  # a foot carrying more than this is in measured contact


def foot_body_ids(mj_model: mujoco.MjModel, foot_site_ids: tuple[int, ...]) -> tuple[int, ...]:
    """The body of each foot site (the contact list names geoms, whose bodies we match)."""
    return tuple(int(mj_model.site_bodyid[s]) for s in foot_site_ids)


def _foot_contacts(mj_model: mujoco.MjModel, mj_data: mujoco.MjData,
                   feet_body_ids: tuple[int, ...]
                   ) -> Iterator[tuple[int, np.ndarray, np.ndarray, int, bool]]:
    """(contact index, its frame (9,), its position (3,), foot, foot is the contact's second
    body) for every contact of MuJoCo's list that involves a foot, in the list's order. Reads
    the list's arrays once (one contact struct per entry costs more than the rest)."""
    if mj_data.ncon == 0:
        return
    contacts = mj_data.contact
    frames, positions = contacts.frame, contacts.pos
    bodies_1 = mj_model.geom_bodyid[contacts.geom1].tolist()
    bodies_2 = mj_model.geom_bodyid[contacts.geom2].tolist()
    for i, (b1, b2) in enumerate(zip(bodies_1, bodies_2)):
        for foot, body in enumerate(feet_body_ids):
            if body in (b1, b2):
                yield i, frames[i], positions[i], foot, body == b2


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors, NumPy's products and differences in `np.cross`'s order (the same
    bits), on Python floats: np.cross costs ~25 µs for one pair."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def foot_contact_forces(mj_model: mujoco.MjModel, mj_data: mujoco.MjData,
                        feet_body_ids: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(n_feet, 3) total contact force on each foot body (world frame, on the robot) and the
    (n_feet,) flags of feet carrying more than `CONTACT_FORCE_THRESHOLD_N`."""
    forces = np.zeros((len(feet_body_ids), 3))
    wrench = np.zeros(6)
    for i, frame, _, foot, second in _foot_contacts(mj_model, mj_data, feet_body_ids):
        mujoco.mj_contactForce(mj_model, mj_data, i, wrench)
        f_world = frame.reshape(3, 3).T @ wrench[:3]
        forces[foot] += f_world if second else -f_world
    return forces, np.linalg.norm(forces, axis=1) > CONTACT_FORCE_THRESHOLD_N


def foot_slip_speeds(mj_model: mujoco.MjModel, mj_data: mujoco.MjData,
                     feet_body_ids: tuple[int, ...], foot_site_ids: tuple[int, ...]) -> np.ndarray:
    """(n_feet,) tangential speed [m/s] of each foot at its contact point with the ground, NaN
    for a foot without contact. The contact point's velocity is the foot's rigid-body velocity
    there (site velocity plus omega x offset), so a rolling foot sphere does not count as slip."""
    speeds = np.full(len(feet_body_ids), np.nan)
    vel = np.zeros(6)
    for _, frame, pos, foot, _ in _foot_contacts(mj_model, mj_data, feet_body_ids):
        site = foot_site_ids[foot]
        mujoco.mj_objectVelocity(mj_model, mj_data, mujoco.mjtObj.mjOBJ_SITE, site, vel, 0)
        v = vel[3:] + _cross3(vel[:3], pos - mj_data.site_xpos[site])
        normal = frame[:3]
        tangential = float(np.linalg.norm(v - (v @ normal) * normal))
        speeds[foot] = tangential if np.isnan(speeds[foot]) else max(speeds[foot], tangential)
    return speeds
