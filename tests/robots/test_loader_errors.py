"""Every way load_robot refuses a file: one modified copy of the shipped MJCF per bad input.

Each test asserts the error type and that the message names the file and the problem. The cases that
only Pinocchio rejects were found by trying them (pin 4.1.0, mujoco 4.0.1): MuJoCo accepts all of them.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import pytest

from robots import DEFAULT_MJCF_PATH, load_robot
from robots.exceptions import RobotFileError, RobotModelError, RobotModelMismatchError

SOURCE = DEFAULT_MJCF_PATH.read_text()
LF_FOOT_SITE = '<site name="LF_FOOT" pos="0.08795 0.01305 -0.31547" size="0.01"/>'
LF_FOOT_GEOM = '<geom name="LF_FOOT_GEOM" class="foot" pos="0.08795 0.01305 -0.31547"/>'
IMU_SITE = '<site name="imu" pos="0 0 0" size="0.01"/>'
LF_LEG_START = '      <body name="LF_HIP"'
RF_LEG_START = '      <body name="RF_HIP"'


def _edit(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, f"test fixture out of date: {old!r} occurs {text.count(old)} times"
    return text.replace(old, new)


def _write(tmp_path: Path, text: str, name: str = "robot.xml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _without_keyframes(text: str) -> str:
    start, end = text.index("  <keyframe>"), text.index("</keyframe>") + len("</keyframe>")
    return text[:start] + text[end:]


def _with_lf_leg_included(tmp_path: Path, text: str) -> str:
    """Move the LF leg into a second file pulled in with <include> (valid MJCF, MuJoCo merges it)."""
    start, end = text.index(LF_LEG_START), text.index(RF_LEG_START)
    (tmp_path / "lf_leg.xml").write_text("<mujoco>\n" + text[start:end] + "</mujoco>\n")
    return text[:start] + '      <include file="lf_leg.xml"/>\n' + text[end:]


def test_unmodified_copy_loads(tmp_path):
    """Control: the copy mechanism itself does not break anything."""
    robot = load_robot(_write(tmp_path, SOURCE))
    assert robot.n_feet == 4 and robot.n_joints == 12


def test_missing_file(tmp_path):
    path = tmp_path / "no_such_robot.xml"
    with pytest.raises(RobotFileError, match="not found") as info:
        load_robot(path)
    assert str(path) in str(info.value)


def test_unparsable_xml(tmp_path):
    path = _write(tmp_path, SOURCE[: len(SOURCE) // 2])  # truncated mid-element
    with pytest.raises(RobotFileError, match="MuJoCo cannot parse") as info:
        load_robot(path)
    assert str(path) in str(info.value)
    assert "XML" in str(info.value)


def test_missing_foot_site_is_added_at_the_foot_sphere(tmp_path):
    """The loader finds the foot by its geom: a file without the site gets one, in both libraries,
    at the sphere's centre (where the shipped file has its own)."""
    path = _write(tmp_path, _edit(SOURCE, LF_FOOT_SITE, ""))
    robot = load_robot(path)
    shipped = load_robot()
    assert robot.additions.foot_sites == (("LF_SHANK", "LF_FOOT", (0.08795, 0.01305, -0.31547)),)
    data, ref = mujoco.MjData(robot.mj_model), mujoco.MjData(shipped.mj_model)
    data.qpos[:] = shipped.keyframe_qpos("standing")
    ref.qpos[:] = shipped.keyframe_qpos("standing")
    mujoco.mj_kinematics(robot.mj_model, data)
    mujoco.mj_kinematics(shipped.mj_model, ref)
    gap = data.site_xpos[list(robot.foot_site_ids)] - ref.site_xpos[list(shipped.foot_site_ids)]
    assert abs(gap).max() < 1e-12


def test_missing_foot_geom(tmp_path):
    path = _write(tmp_path, _edit(SOURCE, LF_FOOT_GEOM, ""))
    with pytest.raises(RobotModelError, match="has no foot: no colliding sphere geom on body "
                                              "'LF_SHANK'") as info:
        load_robot(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_two_legs(tmp_path):
    text = _without_keyframes(SOURCE)
    for leg in ("LH", "RH"):
        start = text.index(f'      <body name="{leg}_HIP"')
        end = (text.index('      <body name="RH_HIP"') if leg == "LH"
               else text.index("    </body>\n  </worldbody>"))
        text = text[:start] + text[end:]
        text = "\n".join(line for line in text.splitlines() if f'joint="{leg}_' not in line) + "\n"
    with pytest.raises(RobotModelError, match=r"found 2 leg\(s\) below the base .*needs 4") as info:
        load_robot(_write(tmp_path, text))
    assert "\n" not in str(info.value)


def test_no_floating_base(tmp_path):
    path = _write(tmp_path, _edit(_without_keyframes(SOURCE), '<freejoint name="root"/>', ""))
    with pytest.raises(RobotModelError, match="no floating base") as info:
        load_robot(path)
    assert str(path) in str(info.value)


def test_include_is_rejected_with_a_clear_message(tmp_path):
    """Pinocchio silently skips <include>: the loader refuses it before either library parses."""
    path = _write(tmp_path, _with_lf_leg_included(tmp_path, SOURCE))
    assert mujoco.MjModel.from_xml_path(str(path)).nq == 19  # MuJoCo merges the included leg
    with pytest.raises(RobotFileError, match="uses <include>") as info:
        load_robot(path)
    assert str(path) in str(info.value)
    assert "self-contained" in str(info.value)


def test_include_without_keyframes_is_rejected_too(tmp_path):
    """Without keyframes Pinocchio would load the file minus the included leg (nq 16 vs 19)."""
    path = _write(tmp_path, _with_lf_leg_included(tmp_path, _without_keyframes(SOURCE)))
    with pytest.raises(RobotFileError, match="uses <include>") as info:
        load_robot(path)
    assert str(path) in str(info.value)


def test_joint_ref_shifts_pinocchio_limits_and_is_a_mismatch(tmp_path):
    """Pinocchio re-zeroes a joint with `ref` and shifts its limits; MuJoCo keeps the range."""
    text = SOURCE.replace('<joint name="LF_HAA" axis="1 0 0"', '<joint name="LF_HAA" axis="1 0 0" ref="0.1"')
    assert text != SOURCE
    path = _write(tmp_path, text)
    with pytest.raises(RobotModelMismatchError, match="joint 'LF_HAA' has range") as info:
        load_robot(path)
    assert str(path) in str(info.value)


def test_foot_site_inside_frame_is_invisible_to_pinocchio(tmp_path):
    """MuJoCo's <frame> is valid MJCF, but Pinocchio drops the sites inside it."""
    text = _edit(SOURCE, LF_FOOT_SITE, f"<frame>{LF_FOOT_SITE}</frame>")
    path = _write(tmp_path, text)
    assert (
        mujoco.mj_name2id(
            mujoco.MjModel.from_xml_path(str(path)), mujoco.mjtObj.mjOBJ_SITE, "LF_FOOT"
        )
        >= 0
    )
    with pytest.raises(
        RobotModelMismatchError, match="Pinocchio has no frame for foot site 'LF_FOOT'"
    ) as info:
        load_robot(path)
    assert str(path) in str(info.value)


def test_mass_from_non_colliding_geom_disagrees(tmp_path):
    """A body whose 2 kg come only from a visual geom: MuJoCo counts it (inertiafromgeom), Pinocchio not."""
    text = _edit(SOURCE, 'inertiafromgeom="false"', 'inertiafromgeom="auto"')
    payload = (
        '<body name="payload" pos="0 0 0.15">'
        '<geom type="box" size="0.05 0.05 0.05" mass="2" contype="0" conaffinity="0"/></body>'
    )
    text = _edit(text, IMU_SITE, IMU_SITE + payload)
    path = _write(tmp_path, text)
    with pytest.raises(RobotModelMismatchError, match="total mass differs") as info:
        load_robot(path)
    message = str(info.value)
    assert str(path) in message
    assert "MuJoCo 46.965180000 kg" in message and "Pinocchio 44.965180000 kg" in message


def test_joint_without_actuator(tmp_path):
    path = _write(
        tmp_path, _edit(SOURCE, '<motor name="RH_KFE" joint="RH_KFE" ctrlrange="-80 80"/>', "")
    )
    with pytest.raises(RobotModelError, match=r"joint 'RH_KFE' has no actuator") as info:
        load_robot(path)
    assert str(path) in str(info.value)
