"""The mesh-free NAO URDF: made offline, names no file, keeps every joint, loads in PyBullet."""

import socket
import xml.etree.ElementTree as ET

import pytest

from ghdbn_torch.robot import NaoArm, mesh_free_urdf_text, nao_urdf_text, primitive_urdf_path
from ghdbn_torch.robot.arm import ARM_JOINTS


def _joints(text):
    """Every joint as (name, type, parent, child, origin, axis, limit) attribute tuples."""
    rows = {}
    for joint in ET.fromstring(text).findall("joint"):
        def attrs(tag, joint=joint):
            element = joint.find(tag)
            return tuple(sorted(element.attrib.items())) if element is not None else None

        rows[joint.get("name")] = (
            joint.get("type"), attrs("parent"), attrs("child"), attrs("origin"), attrs("axis"), attrs("limit")
        )
    return rows


@pytest.fixture
def offline(monkeypatch):
    """Any attempt to open a network connection fails the test."""

    def refuse(*args, **kwargs):
        raise AssertionError("the mesh-free URDF must be made without network access")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


def test_source_names_meshes_copy_names_none():
    source = nao_urdf_text()
    assert source.count("<mesh") > 0  # the shipped URDF does reference (absent) meshes
    copy = mesh_free_urdf_text(source)
    assert "<mesh" not in copy and "filename" not in copy


def test_copy_keeps_every_joint_exactly():
    source = nao_urdf_text()
    before, after = _joints(source), _joints(mesh_free_urdf_text(source))
    assert len(before) > 70
    assert before == after


def test_boxes_replace_meshes_with_sensible_sizes():
    meshed = {link.get("name") for link in ET.fromstring(nao_urdf_text()).iter("link")
              if link.find(".//mesh") is not None}
    sizes = {}
    for link in ET.fromstring(mesh_free_urdf_text()).iter("link"):
        for box in link.iter("box"):
            sizes.setdefault(link.get("name"), []).append([float(v) for v in box.get("size").split()])
    assert meshed and meshed <= set(sizes)
    hand = sizes["r_wrist"][0]
    assert all(0.03 < side < 0.1 for side in hand), hand  # a NAO hand is a few cm
    assert all(0.01 <= side <= 0.2 for name in meshed for box in sizes[name] for side in box)


def test_generation_offline_into_cache_and_rebuilt_if_missing(tmp_path, offline):
    path = primitive_urdf_path(tmp_path)
    assert path.parent == tmp_path and path.is_file()
    assert not (tmp_path / "meshes").exists()
    stamp = path.stat().st_mtime_ns
    assert primitive_urdf_path(tmp_path) == path and path.stat().st_mtime_ns == stamp  # cached
    path.unlink()
    assert primitive_urdf_path(tmp_path) == path and path.is_file()  # rebuilt
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left behind


def test_cache_dir_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("GHDBN_TORCH_CACHE", str(tmp_path / "cache"))
    assert primitive_urdf_path().parent == tmp_path / "cache"


def test_pybullet_loads_copy_without_meshes(tmp_path, offline):
    import pybullet as p

    path = primitive_urdf_path(tmp_path)
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
        names = [p.getJointInfo(robot, i, physicsClientId=client)[1].decode()
                 for i in range(p.getNumJoints(robot, physicsClientId=client))]
    finally:
        p.disconnect(physicsClientId=client)
    assert set(ARM_JOINTS) <= set(names)
    assert len(names) == len(_joints(nao_urdf_text()))


def test_chain_is_the_five_joint_right_arm_with_urdf_limits():
    arm = NaoArm()
    assert arm.joint_names == ARM_JOINTS
    joints = {j.get("name"): j for j in ET.fromstring(nao_urdf_text()).findall("joint")}
    for i, name in enumerate(ARM_JOINTS):
        limit = joints[name].find("limit")
        assert arm.lower[i].item() == pytest.approx(float(limit.get("lower")))
        assert arm.upper[i].item() == pytest.approx(float(limit.get("upper")))
    assert arm.hand_offset.tolist() == pytest.approx([0.05775, 0.0, -0.01213])
