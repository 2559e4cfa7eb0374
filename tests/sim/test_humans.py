"""Skinned human avatars (sim.humans): the MakeHuman readers, the shipped mesh, skinning on the mocap bodies,
mesh-mode rendering, and capsules staying the default."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim.avatar import AVATAR_GROUP, GHOST_ALPHA, AvatarGeoms, AvatarShape, finger_bone_index
from sim.humans.asset import ASSET_PATH, REGIONS, HumanAssetError, load_human_mesh
from sim.humans.makehuman import MakeHumanError, read_obj, read_skeleton, read_weights
from sim.humans.rig import body_for_bone
from sim.humans.skin import HIDDEN_SKIN_GROUP, participant_rest, skin_owner_geoms
from sim.scene import SceneError, build_scene
from sim.world import PersonSpec, World, WorldConfig

SHARED = Path(__file__).resolve().parents[3] / "shared" / "assets" / "makehuman"


# --- readers on small files of our own ----------------------------------------------------------------
def test_obj_reader_splits_quads_and_converts_axes(tmp_path):
    obj = tmp_path / "m.obj"
    obj.write_text("v 10 0 0\nv 0 10 0\nv 0 0 10\nv 10 10 0\nvt 0 0\ng body\nf 1/1 2/1 4/1 3/1\ng joint-a\nf 1 2 3\n")
    mesh = read_obj(obj)
    # participant frame: x = 0.1 Z, y = 0.1 X, z = 0.1 Y
    np.testing.assert_allclose(mesh.vertices[0], [0.0, 1.0, 0.0])
    np.testing.assert_allclose(mesh.vertices[1], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(mesh.vertices[2], [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(mesh.groups["body"], [[0, 1, 3], [0, 3, 2]])
    np.testing.assert_array_equal(mesh.polygons["body"], [0, 0])
    assert mesh.groups["joint-a"].shape == (1, 3)


def test_readers_name_the_file_and_field(tmp_path):
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nf 1 2 9\n")
    with pytest.raises(MakeHumanError, match="bad.obj"):
        read_obj(bad)
    skel = tmp_path / "s.mhskel"
    skel.write_text(json.dumps({"bones": {"a": {"head": "a_h", "tail": "nope", "parent": None}},
                                "joints": {"a_h": [0, 1]}}))
    with pytest.raises(MakeHumanError, match="a.tail.*'nope'"):
        read_skeleton(skel, np.zeros((2, 3)))
    skel.write_text(json.dumps({"bones": {"a": {"head": "a_h", "tail": "a_t", "parent": None}},
                                "joints": {"a_h": [0, 1], "a_t": [2]}}))
    rig = read_skeleton(skel, np.array([[0.0, 0, 0], [2.0, 0, 0], [0, 0, 1.0]]))
    np.testing.assert_allclose(rig.head["a"], [1.0, 0, 0])   # a joint is the centre of its vertices
    np.testing.assert_allclose(rig.tail["a"], [0, 0, 1.0])
    w = tmp_path / "w.mhw"
    w.write_text(json.dumps({"weights": {"a": [[0, 0.25], [5, 0.75]]}}))
    with pytest.raises(MakeHumanError, match="weights.a"):
        read_weights(w, 3)


def test_makehuman_bones_collapse_onto_the_avatar_bodies():
    assert body_for_bone("upperarm02.R") == "r_upper_arm"
    assert body_for_bone("lowerarm01.L") == "l_forearm"
    assert body_for_bone("metacarpal3.L") == "l_palm"
    assert body_for_bone("finger1-1.L") == f"l_finger{finger_bone_index(2, 1)}"     # thumb CMC -> MCP
    assert body_for_bone("finger2-3.R") == f"r_finger{finger_bone_index(8, 7)}"     # index DIP -> tip
    assert body_for_bone("finger5-1.L") == f"l_finger{finger_bone_index(18, 17)}"   # little MCP -> PIP
    assert body_for_bone("toe3-2.R") == "r_foot"
    assert body_for_bone("spine05") == "hips" and body_for_bone("spine02") == "torso"
    assert body_for_bone("neck02") == "neck" and body_for_bone("jaw") == "head"
    assert body_for_bone("clavicle.L") == "shoulders"


# --- the shipped asset ----------------------------------------------------------------------------------
def test_shipped_mesh_is_small_complete_and_normalised():
    assert ASSET_PATH.is_file() and ASSET_PATH.stat().st_size < 1.5e6
    mesh = load_human_mesh()
    v, f = mesh.vertices, mesh.faces
    assert 1500 <= len(v) <= 6000 and 3000 <= len(f) <= 8000
    np.testing.assert_allclose(mesh.bone_weight.sum(1), 1.0, atol=1e-5)
    assert np.all(mesh.bone_weight >= 0)
    assert set(np.unique(mesh.region)) == set(range(len(REGIONS)))
    assert v[:, 2].min() == pytest.approx(0.0, abs=2e-3) and 1.55 < v[:, 2].max() < 1.80   # soles at z=0
    dense = mesh.dense_weights()
    names = AvatarGeoms.BODY_NAMES
    unbound = {"hair", "phone"} | {f"{side}_finger{finger_bone_index(1, 0)}" for side in "lr"}  # wrist->CMC: the palm
    for body in names:
        if body not in unbound:
            assert dense[:, names.index(body)].max() > 0.3, f"no vertex follows {body}"
    # every finger bone carries the skin near its own keypoints
    kp = mesh.rest_keypoints
    tip = kp[91 + 8]
    near = np.argmin(np.linalg.norm(v - tip, axis=1))
    assert np.linalg.norm(v[near] - tip) < 0.01
    assert names[mesh.bone_index[near, np.argmax(mesh.bone_weight[near])]] == f"l_finger{finger_bone_index(8, 7)}"
    meta = mesh.meta
    assert meta["licence"] == "CC0-1.0" and "makehumancommunity/makehuman@" in meta["source"]
    readme = (ASSET_PATH.parent / "README.md").read_text()
    for sha in meta["sha256"].values():
        assert sha in readme
    assert "python -m sim.humans build" in readme


def test_a_bad_mesh_file_is_named(tmp_path):
    with pytest.raises(HumanAssetError, match="missing"):
        load_human_mesh(tmp_path / "none.npz")
    z = dict(np.load(ASSET_PATH))
    z["bone_weight"] = z["bone_weight"] * 2
    bad = tmp_path / "bad.npz"
    np.savez(bad, **z)
    with pytest.raises(HumanAssetError, match="bone_weight"):
        load_human_mesh(bad)


@pytest.mark.skipif(not (SHARED / "base.obj").is_file(), reason="the MakeHuman sources are not beside the repo")
def test_build_reproduces_the_shipped_counts(tmp_path):
    pytest.importorskip("fast_simplification")
    from sim.humans.build import build, write

    arrays = build(SHARED, 5000)
    write(arrays, SHARED, 5000, tmp_path / "h.npz")
    shipped = load_human_mesh()
    built = load_human_mesh(tmp_path / "h.npz")
    assert built.faces.shape == shipped.faces.shape and built.vertices.shape == shipped.vertices.shape
    np.testing.assert_allclose(built.vertices, shipped.vertices, atol=1e-6)


def test_build_command_exits_2_on_a_missing_source(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sim.humans", "build", "--source", str(tmp_path), "--out",
                        str(tmp_path / "x.npz")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "base.obj" in r.stderr and "Traceback" not in r.stderr


# --- skinning on the mocap bodies ------------------------------------------------------------------------
def _skin_vertices(world: World) -> np.ndarray:
    """World positions of every skin vertex as MuJoCo's visualiser computes them."""
    m, d = world.model, world.data
    scn = mujoco.MjvScene(m, maxgeom=2000)
    mujoco.mjv_updateScene(m, d, mujoco.MjvOption(), None, mujoco.MjvCamera(), mujoco.mjtCatBit.mjCAT_ALL, scn)
    return np.array(scn.skinvert).reshape(-1, 3)


@pytest.fixture(scope="module")
def mesh_world():
    w = World(WorldConfig(avatar="mesh", lidar=None, robot_dynamics=False, max_people=1), seed=0)
    yield w
    w.close()


def test_skin_follows_the_forearm_and_the_fingers(mesh_world, waving_recording):
    w = mesh_world
    w.reset([PersonSpec(waving_recording, 2.0, 0.0)])
    body = w.model.body("p0/r_forearm").id
    kp = w.keypoints_3d(0)
    verts = _skin_vertices(w)
    near_wrist = np.argmin(np.linalg.norm(verts - (0.8 * kp[10] + 0.2 * kp[8]), axis=1))
    assert np.linalg.norm(verts[near_wrist] - (0.8 * kp[10] + 0.2 * kp[8])) < 0.06

    def local(p):
        return w.data.xmat[body].reshape(3, 3).T @ (p - w.data.xpos[body])

    before_world, before_local = verts[near_wrist].copy(), local(verts[near_wrist])
    for _ in range(5):   # a quarter of the 1.5 Hz wave: the hand at its far side
        w.step()
    verts = _skin_vertices(w)
    moved = np.linalg.norm(verts[near_wrist] - before_world)
    assert moved > 0.05                                                # the wave moved the wrist ...
    assert np.linalg.norm(local(verts[near_wrist]) - before_local) < 0.01   # ... and the skin rode the forearm
    kp = w.keypoints_3d(0)
    tips = kp[[112 + 4, 112 + 8, 112 + 12, 112 + 16, 112 + 20, 0]]     # right fingertips and the nose
    gaps = np.min(np.linalg.norm(verts[None] - tips[:, None], axis=2), axis=1)
    assert np.all(gaps < 0.02), gaps


def test_refit_scales_the_mesh_to_the_participant_without_recompiling(mesh_world, standing_recording):
    from sim.motion.human import Body, Pose, forward_kinematics
    from sim.motion.recording import Recording

    w = mesh_world
    model_id = id(w.model)
    tops = []
    for stature in (1.55, 1.95):
        body = Body.from_stature(stature)
        joints = forward_kinematics(body, Pose.standing(body, 10)).astype(np.float32)
        rec = Recording(joints, 30.0, "idle", "tall", np.zeros((0, 2), np.float32), {"stature_m": stature})
        w.reset([PersonSpec(rec, 2.0, 0.0)])
        verts = _skin_vertices(w)
        kp = w.keypoints_3d(0)
        top = verts[:, 2].max()
        assert kp[0, 2] + 0.05 < top < kp[0, 2] + 0.25          # the crown sits above the recording's nose
        assert verts[:, 2].min() < kp[15, 2]                    # and the soles below its ankles
        tops.append(top)
    assert id(w.model) == model_id
    assert tops[1] - tops[0] > 0.3


def test_participant_rest_takes_the_recording_lengths(standing_recording):
    mesh = load_human_mesh()
    shape = AvatarShape.from_recording(standing_recording.joints.astype(np.float64), standing_recording.meta)
    kp = participant_rest(mesh.rest_keypoints, shape)
    assert np.linalg.norm(kp[9] - kp[7]) == pytest.approx(2 * shape.bone_half["l_forearm"], rel=1e-6)
    assert np.linalg.norm(kp[13] - kp[11]) == pytest.approx(2 * shape.bone_half["l_thigh"], rel=1e-6)
    np.testing.assert_allclose(kp[91], kp[9])       # the hand starts at the wrist


# --- rendering ------------------------------------------------------------------------------------------
def test_mesh_world_shows_a_person_where_the_keypoints_project(mesh_world, waving_recording):
    w = mesh_world
    w.reset([])
    empty = w.camera.read().rgb.astype(np.int16)
    w.reset([PersonSpec(waving_recording, 2.5, 0.0)])
    for _ in range(5):
        w.step()
    rgb = w.camera.read().rgb.astype(np.int16)
    mask = np.abs(rgb - empty).max(2) > 12
    ob = w.observation(0)
    body = [k for k in range(17) if ob.in_frame[k] and k not in (3, 4)]
    uv = np.round(ob.uv[body]).astype(int)
    hit = [mask[max(v - 3, 0): v + 4, max(u - 3, 0): u + 4].any() for u, v in uv]
    assert np.mean(hit) == 1.0, [k for k, h in zip(body, hit) if not h]
    ys, xs = np.nonzero(mask)
    # the silhouette spans the keypoints, and not much more (no stray capsules or far-off geometry)
    assert xs.min() <= uv[:, 0].min() and xs.max() >= uv[:, 0].max()
    assert xs.max() - xs.min() < 1.6 * (ob.uv[body, 0].max() - ob.uv[body, 0].min()) + 60
    # the capsules are there for rays and contacts but not for the camera: without the skins, nothing shows
    m = w.model
    saved = m.mat_rgba.copy()
    skins = [m.skin_matid[s] for s in range(m.nskin)]
    m.mat_rgba[skins, 3] = 0.0
    try:
        bare = w.camera.read().rgb.astype(np.int16)
    finally:
        m.mat_rgba[:] = saved
    assert np.abs(bare - empty).max() <= 3
    av = w.avatars[0]
    assert np.all(m.geom_rgba[np.delete(av.geom_ids, av.index["phone"]), 3] == GHOST_ALPHA)
    _, _, geom = w.camera.ray_hits(w.keypoints_3d(0)[[0]])   # rays still stop on the capsules
    assert w.model.geom(int(geom[0])).name == "p0/head"


def test_skins_map_to_their_avatars_geoms_and_parked_slots_hide_theirs(standing_recording):
    with World(WorldConfig(avatar="mesh", lidar=None, robot_dynamics=False, max_people=2), seed=0) as w:
        m = w.model
        owner = skin_owner_geoms(m)
        assert m.nskin == 2 * len(REGIONS) and np.all(owner >= 0)
        for s in range(m.nskin):
            prefix = m.skin(s).name.split("/")[0]
            assert m.geom(int(owner[s])).name.startswith(prefix + "/")
        w.reset([PersonSpec(standing_recording, 2.0, 0.0)])
        shown, parked = (w.avatars[k].skin.skin_ids for k in (0, 1))
        assert np.all(m.skin_group[shown] == AVATAR_GROUP) and np.all(m.skin_group[parked] == HIDDEN_SKIN_GROUP)
        w.reset([PersonSpec(standing_recording, 2.0, 0.0)] * 2)
        assert np.all(m.skin_group[parked] == AVATAR_GROUP)
        w.reset([])
        assert np.all(m.skin_group[shown] == HIDDEN_SKIN_GROUP)


def test_capsules_stay_the_default_and_unknown_kinds_are_named():
    assert WorldConfig().avatar == "capsule"
    spec, avatars = build_scene("indoor", 1)
    m = spec.compile()
    assert m.nskin == 0 and not avatars[0].twist and avatars[0].skin is None
    with pytest.raises(SceneError, match="WorldConfig.avatar"):
        build_scene("indoor", 1, avatar="robot")


def test_twist_frames_only_turn_capsules_about_their_own_axis(waving_recording):
    """Mesh mode's stable twist frames give every capsule the same axis as the default frames."""
    from sim.avatar import body_frames

    kp = waving_recording.joints[30].astype(np.float64)
    p0, q0 = body_frames(kp, (0.09, 0.08, 0.115), None, False)
    p1, q1 = body_frames(kp, (0.09, 0.08, 0.115), None, True)
    np.testing.assert_allclose(p0, p1)
    z0 = Rotation.from_quat(q0, scalar_first=True).apply([0, 0, 1])
    z1 = Rotation.from_quat(q1, scalar_first=True).apply([0, 0, 1])
    np.testing.assert_allclose(z0, z1, atol=1e-9)
