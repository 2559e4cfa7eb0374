"""Our primitive G1 model: names, tree, camera height, and agreement with the official model."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from sg.hardware.g1_motions import JOINT_NAMES, STAND_CTRL
from sim.g1 import G1_XML

SHARED = Path(__file__).resolve().parents[3] / "shared" / "reference" / "g1"
FACTS = SHARED / "g1_kinematics.json"
MENAGERIE = SHARED / "menagerie" / "unitree_g1" / "g1.xml"


@pytest.fixture(scope="module")
def g1():
    model = mujoco.MjModel.from_xml_path(str(G1_XML))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    mujoco.mj_forward(model, data)
    return model, data


def test_model_has_the_29_unitree_hinges_in_motor_order(g1):
    model, _ = g1
    hinges = [model.joint(k).name for k in range(model.njnt) if model.jnt_type[k] == mujoco.mjtJoint.mjJNT_HINGE]
    assert tuple(hinges) == JOINT_NAMES
    assert model.nu == 29
    assert [model.actuator(k).name for k in range(model.nu)] == list(JOINT_NAMES)
    assert model.nbody == 31  # world + 30 links
    assert abs(model.body_subtreemass[1] - 33.341) < 0.01


def test_head_camera_height_and_mounts(g1):
    model, data = g1
    greeter = model.camera("head_cam").id
    factory = model.camera("head_cam_factory").id
    assert abs(data.cam_xpos[greeter][2] - 1.264) < 0.005
    np.testing.assert_allclose(data.cam_xpos[factory], data.cam_xpos[greeter])
    forward = lambda c: -data.cam_xmat[c].reshape(3, 3)[:, 2]  # noqa: E731
    assert np.degrees(np.arcsin(-forward(factory)[2])) == pytest.approx(47.6, abs=0.1)
    assert np.degrees(np.arcsin(-forward(greeter)[2])) == pytest.approx(-2.0, abs=0.1)  # 2 deg up
    assert model.cam_fovy[greeter] == pytest.approx(42.5)


def test_stand_keyframe_matches_the_facts_table(g1):
    model, _ = g1
    np.testing.assert_allclose(model.key("stand").ctrl, STAND_CTRL)
    lo, hi = model.actuator_ctrlrange.T
    assert np.all(lo < hi)
    assert np.all((STAND_CTRL >= lo) & (STAND_CTRL <= hi))


@pytest.mark.skipif(not FACTS.is_file(), reason="shared/reference facts table not present")
def test_generator_reproduces_the_committed_xml():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_g1_mjcf", G1_XML.parents[2] / "tools" / "make_g1_mjcf.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.build_xml(json.loads(FACTS.read_text())) == G1_XML.read_text()


@pytest.mark.skipif(not MENAGERIE.is_file(), reason="menagerie reference model not present")
def test_kinematics_agree_with_the_official_mesh_model(g1):
    ours, our_data = g1
    theirs = mujoco.MjModel.from_xml_path(str(MENAGERIE))
    their_data = mujoco.MjData(theirs)
    their_data.qpos[:] = our_data.qpos
    mujoco.mj_forward(theirs, their_data)
    for k in range(1, ours.nbody):
        name = ours.body(k).name
        np.testing.assert_allclose(our_data.xpos[k], their_data.xpos[theirs.body(name).id], atol=1e-5, err_msg=name)
    np.testing.assert_allclose(ours.body_mass[1:], [theirs.body(ours.body(k).name).mass[0] for k in range(1, ours.nbody)])
