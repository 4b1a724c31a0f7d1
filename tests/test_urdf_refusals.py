"""Bad URDFs (and a MuJoCo slave MuJoCo would refuse) are refused in one line naming the
link, joint or key: through the API (``SerialArm.from_urdf``: a ValueError) and through
``teledelay run`` (exit status 2, one line on stderr, no traceback, nothing written).

Every case writes a small URDF: a two-link arm in the x-y plane (``base`` - ``joint1`` -
``link1`` - ``joint2`` - ``link2`` - ``tip_joint`` (fixed) - ``tip``) with one defect.
"""

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from teledelay import ScenarioError, SerialArm, load_scenario  # noqa: E402
from teledelay.cli import main  # noqa: E402

INERTIAL = """    <inertial>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <mass value="{mass}"/>
      <inertia ixx="{ixx}" ixy="{ixy}" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/>
    </inertial>
"""


def inertial(mass="1", ixx="1e-3", ixy="0", iyy="1e-3", izz="1e-3"):
    return INERTIAL.format(mass=mass, ixx=ixx, ixy=ixy, iyy=iyy, izz=izz)


def arm_urdf(link2=None, joint2_type="revolute", joint2_axis="0 0 1", joint2_extra="",
             extra="", tip_name="tip"):
    """The two-link arm, ``link2``'s inertial (None: a sound one) and joint 2 as given."""
    limit = ('<limit lower="-3" upper="3" effort="10" velocity="10"/>'
             if joint2_type != "continuous" else "")
    link2 = inertial() if link2 is None else link2
    return f"""<?xml version="1.0"?>
<robot name="two_link">
  <link name="base"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="10"/>
  </joint>
  <link name="link1">
{inertial()}  </link>
  <joint name="joint2" type="{joint2_type}">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="{joint2_axis}"/>
    {limit}{joint2_extra}
  </joint>
  <link name="link2">
{link2}  </link>
  <joint name="{tip_name}_joint" type="fixed">
    <parent link="link2"/>
    <child link="{tip_name}"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
  </joint>
  <link name="{tip_name}"/>
{extra}</robot>
"""


CASES = {
    "negative mass": (arm_urdf(inertial(mass="-1")),
                      "link 'link2' has a negative mass (-1)"),
    "no inertial": (arm_urdf(""),
                    "link 'link2' has no <inertial>: a link that joint 'joint2' moves needs a "
                    "mass and an inertia"),
    "mass 1e-300": (arm_urdf(inertial(mass="1e-300", ixx="1e-300", iyy="1e-300", izz="1e-300")),
                    "link 'link2' has a mass of 1e-300 kg, below 1e-06 kg: a link that joint "
                    "'joint2' moves must weigh at least that"),
    "NaN mass": (arm_urdf(inertial(mass="nan")),
                 "link 'link2' has a mass that is not a finite number ('nan')"),
    "negative inertia": (arm_urdf(inertial(izz="-1e-3")),
                         "link 'link2' has a negative moment of inertia (izz = -0.001)"),
    "inertia not positive definite": (
        arm_urdf(inertial(ixy="2e-3")),
        "link 'link2' has an inertia that is not positive definite (principal moments "
        "-0.001, 0.001, 0.003)"),
    "triangle inequality": (
        arm_urdf(inertial(izz="5e-3")),
        "link 'link2' has principal moments of inertia 0.001, 0.001, 0.005 that break the "
        "triangle inequality (0.005 > 0.001 + 0.001)"),
    "zero axis, revolute": (arm_urdf(joint2_axis="0 0 0"),
                            "joint 'joint2' has a zero axis (<axis xyz=\"0 0 0\"/>): a revolute "
                            "joint needs a direction"),
    "zero axis, continuous": (arm_urdf(joint2_type="continuous", joint2_axis="0 0 0"),
                              "joint 'joint2' has a zero axis (<axis xyz=\"0 0 0\"/>): a "
                              "continuous joint needs a direction"),
    "mimic": (arm_urdf(joint2_extra='<mimic joint="joint1" multiplier="1" offset="0"/>'),
              "joint 'joint2' mimics joint 'joint1' (<mimic>), and teledelay moves every joint "
              "on its own: lock both, or remove the <mimic>"),
    "closed loop": (arm_urdf(extra='  <joint name="joint3" type="revolute">\n'
                                   '    <parent link="base"/>\n    <child link="link2"/>\n'
                                   '    <axis xyz="0 0 1"/>\n'
                                   '    <limit lower="-3" upper="3" effort="10" velocity="10"/>\n'
                                   '  </joint>\n'),
                    "link 'link2' is the child of two joints ('joint2', 'joint3'): a closed "
                    "loop, and a URDF must be a tree"),
    "link defined twice": (arm_urdf(extra='  <link name="link1"/>\n'),
                           "link 'link1' is defined twice"),
    # F8: a default namespace makes every tag {ns}robot, {ns}link, ...: still checked
    "namespaced robot": (arm_urdf(inertial(mass="-1")).replace(
        '<robot name="two_link">', '<robot name="two_link" xmlns="http://example.com/urdf">'),
        "link 'link2' has a negative mass (-1)"),
    # F10: an axis of norm 1e-300 is a zero axis, and the joint is named, not numbered
    "axis of norm 1e-300": (arm_urdf(joint2_axis="0 0 1e-300"),
                            "joint 'joint2' has a zero axis (<axis xyz=\"0 0 1e-300\"/>, of norm "
                            "1e-300 < 1e-12): a revolute joint needs a direction"),
    # F9: a point mass on joint 2's axis: joint 2 moves nothing, the mass matrix is singular
    "no inertia about the axis": (
        arm_urdf(inertial(ixx="0", iyy="0", izz="0").replace('xyz="0.1 0 0"', 'xyz="0 0 0.1"')),
        "joint 'joint2' moves no inertia about its axis (a revolute joint: the moment about "
        "its axis of every body after it is zero): the mass matrix is singular (smallest "
        "eigenvalue 0, largest 0.051)"),
    # F7: a link welded below a moving joint is part of the body it moves: still checked
    "impossible inertia welded to a moving link": (
        arm_urdf(extra='  <joint name="camera_joint" type="fixed">\n'
                       '    <parent link="link2"/>\n    <child link="camera"/>\n  </joint>\n'
                       f'  <link name="camera">\n{inertial(ixy="2e-3")}  </link>\n'),
        "link 'camera' has an inertia that is not positive definite (principal moments "
        "-0.001, 0.001, 0.003)"),
}

GOOD = arm_urdf()


def malformed_cases():
    """Files urdfdom cannot read, and the reason it gives (the line number is tinyxml2's:
    the line of the element left open)."""
    line_link1 = GOOD.splitlines().index('  <link name="link1">') + 1
    return {
        "mismatched tag": (GOOD.replace("  </link>", "  </lnk>", 1),
                           f"malformed XML at line {line_link1} (XML_ERROR_MISMATCHED_ELEMENT: "
                           "XMLElement name=link)"),
        "empty file": ("", "the file is empty (XML_ERROR_EMPTY_DOCUMENT)"),
        "not XML": ("robot: two links\n", "malformed XML at line 1 (XML_ERROR_PARSING_TEXT)"),
        "no robot element": ('<?xml version="1.0"?>\n<mujoco model="x"/>\n',
                             "Could not find the 'robot' element in the xml file"),
        "unknown joint type": (GOOD.replace('type="revolute"', 'type="hinge"', 1),
                               "Joint [joint1] has no known type [hinge]"),
        "unknown parent link": (GOOD.replace('<parent link="link1"/>', '<parent link="linkX"/>'),
                                "Failed to build tree: parent link [linkX] of joint [joint2] "
                                "not found"),
        "two root links": (GOOD.replace("</robot>", '  <link name="other"/>\n</robot>'),
                           "Failed to find root link: Two root links found: [base] and [other]"),
        # F10: 1 KB of an executable, not "the file is empty"
        "binary file": (BINARY, "not an XML file (binary: byte 0x02 at offset 4)"),
        "binary file, NUL first": ("\x00" * 1024, "not an XML file (binary: byte 0x00 at offset 0)"),
    }


BINARY = "\x7fELF\x02\x01\x01" + "".join(chr(i % 128) for i in range(1017))


MALFORMED = malformed_cases()


def write(tmp_path, text, name="arm.urdf"):
    path = tmp_path / name
    path.write_text(text)
    return path


def run_cli(tmp_path, capfd, *more):
    """``teledelay run`` in this process: (status, stderr lines, out folder); capfd sees
    what C++ writes to file descriptor 2 too. A traceback would fail the test."""
    out = tmp_path / "out"
    status = main(["run", "planar-3link", *more, "--set", 'master.task="xy"',
                   "--set", "master.posture=[0.5, 0.5]", "--out", str(out)])
    captured = capfd.readouterr()
    return status, captured.err.splitlines(), out, captured.out


def assert_one_line(tmp_path, capfd, path, key, detail, tip="tip"):
    status, err, out, stdout = run_cli(tmp_path, capfd, "--set", f'master.urdf="{path}"',
                                       "--set", f'master.tip="{tip}"')
    assert status == 2
    assert err == [f"teledelay: error: {key}: {detail}"], err
    assert stdout == ""
    assert not out.exists()


def test_the_sound_arm_loads(tmp_path):
    """The arm without a defect is read: each refusal below is its one defect's."""
    arm = SerialArm.from_urdf(write(tmp_path, GOOD), "tip", task="xy")
    assert arm.n_joints == 2 and arm.joint_names == ("joint1", "joint2")


@pytest.mark.parametrize("case", list(CASES))
def test_a_physically_impossible_urdf_is_refused_naming_the_link_or_joint(case, tmp_path,
                                                                         capfd):
    text, detail = CASES[case]
    path = write(tmp_path, text)
    with pytest.raises(ValueError) as info:
        SerialArm.from_urdf(path, "tip", task="xy")
    assert str(info.value) == f"source: {detail}"
    assert capfd.readouterr().err == ""  # nothing from the C++ parser
    assert_one_line(tmp_path, capfd, path, "master.urdf", detail)


@pytest.mark.parametrize("case", list(MALFORMED))
def test_a_malformed_urdf_gives_the_parser_reason_in_one_line(case, tmp_path, capfd):
    text, reason = MALFORMED[case]
    path = write(tmp_path, text)
    detail = f"cannot read URDF {str(path)!r}: {reason}"
    with pytest.raises(ValueError) as info:
        SerialArm.from_urdf(path, "tip", task="xy")
    assert str(info.value) == f"source: {detail}"
    assert capfd.readouterr().err == ""
    assert_one_line(tmp_path, capfd, path, "master.urdf", detail)


def test_the_command_line_is_one_line_with_no_parser_noise(tmp_path):
    """The real command, in its own process: urdfdom's C++ lines are not shown."""
    text, reason = MALFORMED["mismatched tag"]
    path = write(tmp_path, text)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "teledelay.cli", "run", "planar-3link",
                           "--set", f'master.urdf="{path}"', "--set", 'master.task="xy"',
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"teledelay: error: master.urdf: cannot read URDF {str(path)!r}: {reason}"]
    assert "Traceback" not in proc.stderr and not out.exists()


def test_an_unknown_tip_lists_the_frames_of_the_moving_chain_nearest_first(tmp_path, capfd):
    path = write(tmp_path, GOOD)
    detail = (f"no frame 'lnk2' in {path}; the frames of its moving chain: link2, link1, tip")
    with pytest.raises(ValueError) as info:
        SerialArm.from_urdf(path, "lnk2", task="xy")
    assert str(info.value) == f"tip: {detail}"
    assert_one_line(tmp_path, capfd, path, "master.tip", detail, tip="lnk2")


def test_a_frame_named_by_a_link_and_a_joint_is_the_link(tmp_path):
    """A joint and a link may share a name (z1's ``gripperStator``): the tip is the link's
    frame, not pinocchio's "please specify the FrameType"."""
    text = GOOD.replace('<joint name="tip_joint"', '<joint name="tip"')
    arm = SerialArm.from_urdf(write(tmp_path, text), "tip", task="xy")
    assert arm.n_joints == 2
    assert arm.forward_kinematics([0.0, 0.0]) == pytest.approx([0.4, 0.0])


@pytest.fixture
def z1():
    from teledelay.models.urdf import robot_path

    try:
        return robot_path("z1")
    except ValueError as exc:
        pytest.skip(f"example-robot-data's z1 is not here: {exc}")


def test_z1_gripper_stator_is_its_link_frame(z1):
    arm = SerialArm.from_urdf("z1", "gripperStator")
    assert arm.joint_names == tuple(f"joint{i}" for i in range(1, 7))
    sc = load_scenario("panda-wall", overrides={"master.urdf": "z1",
                                                "master.tip": "gripperStator",
                                                "master.posture": [0, 1.0, -1.0, 0, 0, 0]})
    assert len(sc["master"]["start"]) == 3
    with pytest.raises(ScenarioError) as info:
        load_scenario("panda-wall", overrides={"master.urdf": "z1", "master.tip": "gripperStatr"})
    assert str(info.value).startswith("master.tip: no frame 'gripperStatr' in z1; the frames of "
                                      "its moving chain: gripperStator, gripperMover, link0")


MUJOCO_LIGHT = ("slave.m1: 1e-09 kg is too light for MuJoCo: a rod of slave.l1 = 0.2 m needs at "
                "least 1.5e-07 kg (its two moments of inertia m l^2/12 = 3.33e-12 kg m^2 must "
                "add up to its axial one, 1e-09)")


def test_a_mujoco_slave_too_light_for_mujoco_is_refused_naming_the_mass(tmp_path, capfd):
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-fig3", overrides={"slave.engine": "mujoco", "slave.m1": 1e-9,
                                               "slave.m2": 1e-9})
    assert str(info.value) == MUJOCO_LIGHT
    out = tmp_path / "out"
    status = main(["run", "paper-fig3", "--set", 'slave.engine="mujoco"', "--set",
                   "slave.m1=1e-9", "--set", "slave.m2=1e-9", "--out", str(out)])
    assert status == 2
    assert capfd.readouterr().err.splitlines() == [f"teledelay: error: {MUJOCO_LIGHT}"]
    assert not out.exists()
    with pytest.raises(ScenarioError, match=r"^slave\.m2: 1e-09 kg is too light for MuJoCo"):
        load_scenario("paper-fig3", overrides={"slave.engine": "mujoco", "slave.m2": 1e-9})


def test_the_mujoco_mass_check_is_mujocos_own():
    """Just above the bound MuJoCo builds the slave, just below it refuses it."""
    mujoco = pytest.importorskip("mujoco")
    from teledelay.plants.mujoco import check_slave_arm, slave_mjcf

    for l1 in (0.2, 0.05, 3.0):
        bound = 6e-9 / l1 ** 2
        for m1, ok in ((bound * (1 + 1e-12), True), (bound * (1 - 1e-12), False)):
            xml = slave_mjcf(m1, 0.2, l1, 0.2, [0.0, -9.81], 1e-3, wall=0.1)
            if ok:
                check_slave_arm(m1, 0.2, l1, 0.2)
                mujoco.MjModel.from_xml_string(xml)
            else:
                with pytest.raises(ScenarioError, match=r"^slave\.m1: "):
                    check_slave_arm(m1, 0.2, l1, 0.2)
                with pytest.raises(ValueError, match="A \\+ B >= C"):
                    mujoco.MjModel.from_xml_string(xml)


# F7: the masses and inertias checked are those of the links the chosen chain moves

def off_chain(kind="revolute", link_inertial=None, axis="0 0 1"):
    """The two-link arm with a sensor hanging from the base (off the chain to the tip)."""
    limit = ('<limit lower="-1" upper="1" effort="1" velocity="1"/>'
             if kind in ("revolute", "prismatic") else "")
    link_inertial = inertial(ixy="2e-3") if link_inertial is None else link_inertial
    return arm_urdf(extra=f'  <joint name="antenna_joint" type="{kind}">\n'
                          '    <parent link="base"/>\n    <child link="antenna"/>\n'
                          f'    <axis xyz="{axis}"/>\n    {limit}\n  </joint>\n'
                          f'  <link name="antenna">\n{link_inertial}  </link>\n')


@pytest.mark.parametrize("kind", ["revolute", "fixed"])
def test_an_impossible_inertia_off_the_chain_does_not_refuse_the_arm(kind, tmp_path):
    """tiago's base_antenna_left_link, pr2's sensor_mount_link: no joint of the arm moves
    them, so they are not in its dynamics. The same inertia on a moving link is refused."""
    arm = SerialArm.from_urdf(write(tmp_path, off_chain(kind)), "tip", task="xy")
    assert arm.joint_names == ("joint1", "joint2")
    for bad in (inertial(mass="-1"), inertial(mass="nan"), "", inertial(mass="0")):
        assert SerialArm.from_urdf(write(tmp_path, off_chain(kind, bad)), "tip",
                                   task="xy").n_joints == 2
    with pytest.raises(ValueError) as info:
        SerialArm.from_urdf(write(tmp_path, arm_urdf(inertial(ixy="2e-3"))), "tip", task="xy")
    assert str(info.value) == CASES["inertia not positive definite"][1].join(["source: ", ""])
    # the antenna is the arm when its joint moves
    with pytest.raises(ValueError) as info:
        SerialArm.from_urdf(write(tmp_path, off_chain()), "antenna")
    assert str(info.value) == ("source: link 'antenna' has an inertia that is not positive "
                               "definite (principal moments -0.001, 0.001, 0.003)")


def test_the_inertia_of_a_link_only_a_prismatic_joint_carries_is_not_checked(tmp_path):
    """It translates, never turns: only its mass is in the dynamics (PR2's
    sensor_mount_link, on the torso lift). Its mass is still checked."""
    arm = SerialArm.from_urdf(write(tmp_path, off_chain("prismatic")), "antenna")
    assert arm.joint_names == ("antenna_joint",)
    with pytest.raises(ValueError, match=r"^source: link 'antenna' has a negative mass \(-1\)$"):
        SerialArm.from_urdf(write(tmp_path, off_chain("prismatic", inertial(mass="-1"))),
                            "antenna")


def test_a_zero_axis_off_the_chain_is_refused_only_when_it_turns(tmp_path):
    path = write(tmp_path, off_chain(link_inertial=inertial(), axis="0 0 0"))
    assert SerialArm.from_urdf(path, "tip", task="xy").n_joints == 2
    detail = ("source: joint 'antenna_joint' has a zero axis (<axis xyz=\"0 0 0\"/>): a revolute "
              "joint needs a direction")
    for kwargs in ({"lock": {"antenna_joint": 0.5}}, {"tip": "antenna"}):
        with pytest.raises(ValueError) as info:
            SerialArm.from_urdf(path, **{"tip": "tip", "task": "xy", **kwargs})
        assert str(info.value) == detail


def test_a_locked_link_below_the_chain_is_checked_as_welded(tmp_path):
    """With joint 2 locked, link2 is welded to link1: joint 1 carries it, so its inertia
    is checked; without an <inertial> it is a massless frame."""
    bad = write(tmp_path, arm_urdf(inertial(mass="-1")))
    with pytest.raises(ValueError, match=r"^source: link 'link2' has a negative mass \(-1\)$"):
        SerialArm.from_urdf(bad, "link1", task="xy")
    light = write(tmp_path, arm_urdf(""), "light.urdf")
    assert SerialArm.from_urdf(light, "link1", task="xy").n_joints == 1


def example_urdf(relative):
    from teledelay.models.urdf import _example_robot_data_share

    share = _example_robot_data_share()
    path = None if share is None else share / relative
    if path is None or not path.is_file():
        pytest.skip(f"example-robot-data has no {relative} here")
    return path


@pytest.mark.parametrize("relative, tip, n", [
    ("robots/tiago_description/robots/tiago_no_hand.urdf", "arm_tool_link", 8),
    ("robots/pr2_description/urdf/pr2.urdf", "r_gripper_tool_frame", None),
])
def test_the_arms_of_tiago_and_pr2_load_again(relative, tip, n):
    """Refused over base_antenna_left_link and sensor_mount_link, which the arms do not
    move."""
    arm = SerialArm.from_urdf(example_urdf(relative), tip)
    assert n is None or arm.n_joints == n
    assert arm.n_joints >= 7
    assert np.linalg.eigvalsh(arm.mass_matrix(arm.neutral))[0] > 0


def test_the_stderr_redirect_is_undone_whatever_happens(monkeypatch):
    """_quiet_call redirects file descriptor 2 of the whole process: it must come back,
    and the call be made, when the redirect fails or the call raises."""
    import os

    from teledelay.models import urdf

    before = os.fstat(2)
    calls = []
    real_dup2 = os.dup2

    def failing_dup2(fd, fd2, *args):
        if fd2 == 2 and not calls:
            calls.append(fd)
            raise OSError(9, "Bad file descriptor")
        return real_dup2(fd, fd2, *args)

    monkeypatch.setattr(os, "dup2", failing_dup2)
    assert urdf._quiet_call(lambda a: a + 1, 41) == (42, None, "")
    monkeypatch.setattr(os, "dup2", real_dup2)

    def interrupted():
        os.write(2, b"noise\n")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        urdf._quiet_call(interrupted)
    after = os.fstat(2)
    assert (after.st_dev, after.st_ino) == (before.st_dev, before.st_ino)
    result, error, text = urdf._quiet_call(lambda: os.write(2, b"caught\n"))
    assert (result, error, text) == (7, None, "caught\n")
