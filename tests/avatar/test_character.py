"""A motion on the user's own character: a Mixamo-named rig in an A-pose, with other proportions,
rolled bones and a centimetre skeleton under a scaled Armature node, built by the tests."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from avatar.cli import main
from avatar.export.character import load_character, save_on_character
from avatar.export.gltf import accessor, read_glb
from bridge.motion import Motion

from characters import evaluate, limb_errors, mixamo_character

def _motion(T=30):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "bridge"))
    from motion_fixtures import random_motion_joints

    poses, trans, _ = random_motion_joints(T=T, seed=2, scale=0.3)
    return Motion(poses=poses, trans=trans, fps=30.0)


def test_limbs_point_where_the_motions_do_and_the_character_is_kept(tmp_path, caplog):
    mixamo_character(tmp_path / "char.glb")
    m = _motion()
    out = save_on_character([("walk", m)], load_character(tmp_path / "char.glb"), tmp_path / "out.glb")
    assert "mixamo skeleton" in caplog.text
    doc, binary = read_glb(out)
    before, before_bin = read_glb(tmp_path / "char.glb")
    # every node, the mesh, the skin and the bind pose as they were
    assert doc["nodes"] == before["nodes"] and doc["skins"] == before["skins"] and doc["meshes"] == before["meshes"]
    pos = before["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
    np.testing.assert_array_equal(accessor(doc, binary, pos), accessor(before, before_bin, pos))
    err = limb_errors(doc, binary, m.joints())
    assert np.mean(err) <= 3.0 and np.percentile(err, 99) <= 10.0, (np.mean(err), np.percentile(err, 99))


def test_convert_onto_a_character_and_its_errors(tmp_path, capsys):
    mixamo_character(tmp_path / "char.glb", prefix="")  # names without mixamorig:
    _motion().save(tmp_path / "m.npz")
    assert main(["convert", str(tmp_path / "m.npz"), str(tmp_path / "o.glb"), "--character", str(tmp_path / "char.glb")]) == 0
    assert "on char.glb" in capsys.readouterr().out
    assert main(["convert", str(tmp_path / "m.npz"), str(tmp_path / "o.bvh"), "--character", str(tmp_path / "char.glb")]) == 2
    assert "must be a .glb or .fbx" in capsys.readouterr().err
    (tmp_path / "flat.glb").write_bytes(b"not a glb at all, not even close")
    assert main(["convert", str(tmp_path / "m.npz"), str(tmp_path / "p.glb"), "--character", str(tmp_path / "flat.glb")]) == 2
    err = capsys.readouterr().err
    assert "--character" in err and "flat.glb" in err and not (tmp_path / "p.glb").exists()


BLENDER = r"""
import sys, json, bpy, numpy as np
path, out, names, keys = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), json.loads(sys.argv[4])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.context.scene.render.fps, bpy.context.scene.render.fps_base = 30, 1.0  # the motion's: a key a frame
bpy.ops.import_scene.gltf(filepath=path)
arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
first = int(arm.animation_data.action.frame_range[0])
heads = []
for k in keys:
    bpy.context.scene.frame_set(first + k)
    heads.append([tuple(arm.matrix_world @ arm.pose.bones[n].head) for n in names])
h = np.array(heads)
np.save(out, np.stack([h[..., 0], h[..., 2], -h[..., 1]], -1))
"""


def test_blender_imports_the_animated_character(tmp_path):
    from avatar.export.fbx import blender_python
    from bridge.errors import UsageError

    try:
        exe = blender_python()
    except UsageError as e:
        pytest.skip(str(e))
    mixamo_character(tmp_path / "char.glb")
    m = _motion()
    save_on_character([("walk", m)], load_character(tmp_path / "char.glb"), tmp_path / "out.glb")
    doc, binary = read_glb(tmp_path / "out.glb")
    names = [doc["nodes"][j]["name"] for j in doc["skins"][0]["joints"]]
    keys = [0, 15, 29]
    r = subprocess.run([exe, "-c", BLENDER, str(tmp_path / "out.glb"), str(tmp_path / "h.npy"), json.dumps(names),
                        json.dumps(keys)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    got = np.load(tmp_path / "h.npy")
    for i, k in enumerate(keys):
        W = evaluate(doc, binary, 0, k)
        ours = np.array([W[j][:3, 3] for j in doc["skins"][0]["joints"]])
        np.testing.assert_allclose(got[i], ours, atol=1e-4)


UNREAL = {"Hips": "pelvis", "LeftUpLeg": "thigh_l", "RightUpLeg": "thigh_r", "Spine": "spine_01",
          "LeftLeg": "calf_l", "RightLeg": "calf_r", "Spine1": "spine_02", "LeftFoot": "foot_l", "RightFoot": "foot_r",
          "Spine2": "spine_03", "LeftToeBase": "ball_l", "RightToeBase": "ball_r", "Neck": "neck_01",
          "LeftShoulder": "clavicle_l", "RightShoulder": "clavicle_r", "Head": "head", "LeftArm": "upperarm_l",
          "RightArm": "upperarm_r", "LeftForeArm": "lowerarm_l", "RightForeArm": "lowerarm_r", "LeftHand": "hand_l",
          "RightHand": "hand_r"}


def test_an_unreal_mannequins_names_and_spine(tmp_path, caplog):
    """The Unreal mannequin's names (its spine_01..03 spread from SMPL's spine1..3)."""
    from avatar.export.gltf import glb_bytes

    mixamo_character(tmp_path / "m.glb", prefix="", centimetres=False)
    doc, binary = read_glb(tmp_path / "m.glb")
    for n in doc["nodes"]:
        n["name"] = UNREAL.get(n["name"], n["name"])
    (tmp_path / "ue.glb").write_bytes(glb_bytes(doc, binary))
    m = _motion()
    save_on_character([("walk", m)], load_character(tmp_path / "ue.glb"), tmp_path / "out.glb")
    assert "unreal skeleton" in caplog.text
    out, out_bin = read_glb(tmp_path / "out.glb")
    err = limb_errors(out, out_bin, m.joints(), range(0, m.num_frames, 3))
    assert np.mean(err) <= 3.0 and np.percentile(err, 99) <= 10.0, (np.mean(err), np.percentile(err, 99))


VRM = {"Hips": "hips", "Spine": "spine", "Spine1": "chest", "Spine2": "upperChest", "Neck": "neck", "Head": "head"}
for _s in ("Left", "Right"):
    VRM.update({f"{_s}UpLeg": f"{_s.lower()}UpperLeg", f"{_s}Leg": f"{_s.lower()}LowerLeg", f"{_s}Foot": f"{_s.lower()}Foot",
                f"{_s}ToeBase": f"{_s.lower()}Toes", f"{_s}Shoulder": f"{_s.lower()}Shoulder",
                f"{_s}Arm": f"{_s.lower()}UpperArm", f"{_s}ForeArm": f"{_s.lower()}LowerArm", f"{_s}Hand": f"{_s.lower()}Hand"})


@pytest.mark.parametrize("version", ["1.0", "0.x"])
def test_a_vrm_maps_from_its_humanoid_extension(tmp_path, caplog, version):
    """Bones named nothing anyone could map (Bone00 ...): the VRM humanoid extension says which
    is which. VRM 0.x characters face -Z: the motion is turned to face their way."""
    from avatar.export.gltf import glb_bytes

    mixamo_character(tmp_path / "m.glb", prefix="", centimetres=False)
    doc, binary = read_glb(tmp_path / "m.glb")
    human = {}
    for i, n in enumerate(doc["nodes"]):
        if n["name"] in VRM:
            human[VRM[n["name"]]] = i
            n["name"] = f"Bone{i:02d}"
    if version == "1.0":
        doc["extensions"] = {"VRMC_vrm": {"specVersion": "1.0", "humanoid": {
            "humanBones": {k: {"node": v} for k, v in human.items()}}}}
    else:
        doc["extensions"] = {"VRM": {"humanoid": {"humanBones": [{"bone": k, "node": v} for k, v in human.items()]}}}
        doc["nodes"][0]["rotation"] = [0.0, 1.0, 0.0, 0.0]  # the Armature turned: the character faces -Z
    (tmp_path / "c.vrm").write_bytes(glb_bytes(doc, binary))
    m = _motion()
    save_on_character([("walk", m)], load_character(tmp_path / "c.vrm"), tmp_path / "out.glb")
    assert "VRM humanoid" in caplog.text
    out, out_bin = read_glb(tmp_path / "out.glb")
    J = m.joints()
    if version == "0.x":
        J = J * [-1.0, 1.0, -1.0]  # half a turn about Y: where the character's limbs should point
    err = limb_errors(out, out_bin, J, range(0, m.num_frames, 3))
    assert np.mean(err) <= 3.0 and np.percentile(err, 99) <= 10.0, (np.mean(err), np.percentile(err, 99))


RIGIFY = r"""
import sys, bpy, addon_utils
bpy.ops.wm.read_factory_settings(use_empty=True)
addon_utils.enable("rigify", default_set=True)
bpy.ops.object.armature_human_metarig_add()
arm = bpy.context.object
bpy.ops.mesh.primitive_cylinder_add(vertices=16, radius=0.25, depth=1.8, location=(0, 0, 0.9))
body = bpy.context.object
bpy.ops.object.select_all(action="DESELECT")
body.select_set(True)
arm.select_set(True)
bpy.context.view_layer.objects.active = arm
bpy.ops.object.parent_set(type="ARMATURE_AUTO")
bpy.ops.export_scene.gltf(filepath=sys.argv[1], export_format="GLB", export_animations=False)
"""


def test_a_rigify_metarig_that_blender_builds_and_exports(tmp_path, caplog):
    """Blender's own Python builds Rigify's human metarig (159 bones, Z up), skins a body to it
    and exports it with its glTF exporter: its limbs follow the motion's."""
    from avatar.export.fbx import blender_python
    from bridge.errors import UsageError

    try:
        exe = blender_python()
    except UsageError as e:
        pytest.skip(str(e))
    r = subprocess.run([exe, "-c", RIGIFY, str(tmp_path / "rig.glb")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    m = _motion()
    save_on_character([("walk", m)], load_character(tmp_path / "rig.glb"), tmp_path / "out.glb")
    assert "rigify skeleton" in caplog.text
    doc, binary = read_glb(tmp_path / "out.glb")
    node = {doc["nodes"][j]["name"]: j for j in doc["skins"][0]["joints"]}
    pairs = {(1, 4): ("thigh.L", "shin.L"), (4, 7): ("shin.L", "foot.L"), (2, 5): ("thigh.R", "shin.R"),
             (5, 8): ("shin.R", "foot.R"), (16, 18): ("upper_arm.L", "forearm.L"), (18, 20): ("forearm.L", "hand.L"),
             (17, 19): ("upper_arm.R", "forearm.R"), (19, 21): ("forearm.R", "hand.R"),
             (13, 16): ("shoulder.L", "upper_arm.L"), (0, 12): ("spine", "spine.004"), (12, 15): ("spine.004", "spine.006")}
    J = m.joints()
    err = []
    for t in range(0, m.num_frames, 3):
        W = evaluate(doc, binary, 0, t)
        for (a, b), (na, nb) in pairs.items():
            f, s = W[node[nb]][:3, 3] - W[node[na]][:3, 3], J[t, b] - J[t, a]
            err.append(np.degrees(np.arccos(np.clip(f @ s / np.linalg.norm(f) / np.linalg.norm(s), -1, 1))))
    # the limbs to rounding; the spread spine's pelvis-to-neck line to a few degrees
    assert np.mean(err) <= 3.0 and np.percentile(err, 99) <= 10.0, (np.mean(err), np.percentile(err, 99))


def test_batch_puts_every_sample_on_the_character(tmp_path, capsys):
    from avatar.demo import procedural_walk

    mixamo_character(tmp_path / "char.glb")
    J = procedural_walk(seconds=1.0, fps=20.0).joints()[:, :22].astype(np.float32)
    np.save(tmp_path / "results.npy", {"motion": np.stack([J.transpose(1, 2, 0)] * 2), "text": ["walk", "stroll"],
                                       "lengths": np.array([20, 15]), "num_samples": 2, "num_repetitions": 1},
            allow_pickle=True)
    argv = ["batch", str(tmp_path / "results.npy"), "--out", str(tmp_path / "out"), "--workers", "1",
            "--character", str(tmp_path / "char.glb")]
    assert main(argv + ["--ext", ".glb"]) == 0
    doc, _ = read_glb(tmp_path / "out" / "results_s1_r0.glb")
    before, _ = read_glb(tmp_path / "char.glb")
    assert doc["nodes"] == before["nodes"] and doc["animations"][0]["name"] == "stroll"
    assert main(argv + ["--ext", ".mp4"]) == 2
    assert "--character goes with --ext .glb" in capsys.readouterr().err


def test_joints_given_by_matrices_are_animated_as_trs(tmp_path):
    from avatar.export.gltf import glb_bytes
    from bridge.rotations import quat_to_matrix

    mixamo_character(tmp_path / "m.glb", centimetres=False)
    doc, binary = read_glb(tmp_path / "m.glb")
    for n in doc["nodes"][1:23]:  # the joints as matrices (column-major), as some exporters write them
        q = n.pop("rotation")
        M = np.eye(4)
        M[:3, :3] = quat_to_matrix(np.array([q[3], q[0], q[1], q[2]]))
        M[:3, 3] = n.pop("translation")
        n["matrix"] = [float(v) for v in M.T.reshape(-1)]
    (tmp_path / "mat.glb").write_bytes(glb_bytes(doc, binary))
    m = _motion()
    save_on_character([("walk", m)], load_character(tmp_path / "mat.glb"), tmp_path / "out.glb")
    out, out_bin = read_glb(tmp_path / "out.glb")
    assert all("matrix" not in out["nodes"][j] for j in out["skins"][0]["joints"])
    err = limb_errors(out, out_bin, m.joints(), range(0, m.num_frames, 5))
    assert np.mean(err) <= 3.0


def test_an_fbx_character_in_and_out_through_blender(tmp_path, capsys):
    """A character as .fbx (our test rig written by Blender's FBX exporter) is read through
    Blender's importer; the animated character can be written as .fbx too."""
    from avatar.export.fbx import blender_python, glb_to_fbx
    from bridge.errors import UsageError

    try:
        blender_python()
    except UsageError as e:
        pytest.skip(str(e))
    mixamo_character(tmp_path / "char.glb")
    glb_to_fbx(tmp_path / "char.glb", tmp_path / "char.fbx", 30.0)
    m = _motion()
    m.save(tmp_path / "m.npz")
    assert main(["convert", str(tmp_path / "m.npz"), str(tmp_path / "o.glb"), "--character", str(tmp_path / "char.fbx")]) == 0
    doc, binary = read_glb(tmp_path / "o.glb")
    node = {doc["nodes"][j]["name"]: j for j in doc["skins"][0]["joints"]}
    names = {1: "LeftUpLeg", 4: "LeftLeg", 7: "LeftFoot", 16: "LeftArm", 18: "LeftForeArm", 20: "LeftHand"}
    J = m.joints()
    for t in (0, 15, 29):
        W = evaluate(doc, binary, 0, t)
        for a, b in ((1, 4), (4, 7), (16, 18), (18, 20)):
            f = W[node["mixamorig:" + names[b]]][:3, 3] - W[node["mixamorig:" + names[a]]][:3, 3]
            s = J[t, b] - J[t, a]
            assert np.degrees(np.arccos(np.clip(f @ s / np.linalg.norm(f) / np.linalg.norm(s), -1, 1))) < 1.0
    assert main(["convert", str(tmp_path / "m.npz"), str(tmp_path / "o.fbx"), "--character", str(tmp_path / "char.fbx")]) == 0
    assert (tmp_path / "o.fbx").stat().st_size > 10_000


def test_save_map_and_map_for_a_character_no_rule_can_read(tmp_path, capsys):
    """--save-map writes the map used; a character whose bones say nothing is refused naming the
    joints it lacks, and animated with that map given back as --map."""
    from avatar.export.gltf import glb_bytes

    mixamo_character(tmp_path / "m.glb")
    _motion().save(tmp_path / "m.npz")
    base = ["convert", str(tmp_path / "m.npz")]
    assert main(base + [str(tmp_path / "a.glb"), "--character", str(tmp_path / "m.glb"),
                        "--save-map", str(tmp_path / "map.json")]) == 0
    saved = json.loads((tmp_path / "map.json").read_text())
    assert saved["left_hip"] == "mixamorig:LeftUpLeg" and saved["right_wrist"] == "mixamorig:RightHand"
    doc, binary = read_glb(tmp_path / "m.glb")
    rename = {n["name"]: f"b{i:02d}" for i, n in enumerate(doc["nodes"]) if n["name"].startswith("mixamorig:")}
    for n in doc["nodes"]:
        n["name"] = rename.get(n["name"], n["name"])
    (tmp_path / "odd.glb").write_bytes(glb_bytes(doc, binary))
    assert main(base + [str(tmp_path / "b.glb"), "--character", str(tmp_path / "odd.glb")]) == 2
    err = capsys.readouterr().err
    assert "no bone found for SMPL's" in err and "--map" in err
    (tmp_path / "odd.json").write_text(json.dumps({k: rename[v] for k, v in saved.items()}))
    assert main(base + [str(tmp_path / "b.glb"), "--character", str(tmp_path / "odd.glb"), "--map",
                        str(tmp_path / "odd.json")]) == 0
    out, out_bin = read_glb(tmp_path / "b.glb")
    ref, ref_bin = read_glb(tmp_path / "a.glb")
    np.testing.assert_allclose(evaluate(out, out_bin, 0, 10)[5], evaluate(ref, ref_bin, 0, 10)[5], atol=1e-5)


def test_a_gltf_with_external_buffer_and_image_is_read_and_written_as_one_glb(tmp_path, capsys):
    import base64

    mixamo_character(tmp_path / "char.glb")
    doc, binary = read_glb(tmp_path / "char.glb")
    (tmp_path / "char data.bin").write_bytes(binary)
    doc["buffers"] = [{"byteLength": len(binary), "uri": "char%20data.bin"}]
    png = base64.b64decode("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAIAAACQd1PeAAAADElEQVR4nGP4z8AAAAMBAQDJ/pLvAAAAAElFTkSuQmCC")
    (tmp_path / "skin.png").write_bytes(png)
    doc["images"] = [{"uri": "skin.png"}]
    doc["textures"] = [{"source": 0}]
    (tmp_path / "char.gltf").write_text(json.dumps(doc))
    _motion().save(tmp_path / "m.npz")
    assert main(["convert", str(tmp_path / "m.npz"), str(tmp_path / "o.glb"), "--character", str(tmp_path / "char.gltf")]) == 0
    out, out_bin = read_glb(tmp_path / "o.glb")
    assert out["nodes"] == doc["nodes"] and out["skins"] == doc["skins"] and "uri" not in out["buffers"][0]
    view = out["bufferViews"][out["images"][0]["bufferView"]]
    assert out_bin[view["byteOffset"]:view["byteOffset"] + view["byteLength"]] == png  # the texture inside
    pos = doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]
    np.testing.assert_array_equal(accessor(out, out_bin, pos), accessor(*read_glb(tmp_path / "char.glb"), pos))
    assert limb_errors(out, out_bin, _motion().joints()).mean() <= 3.0
    (tmp_path / "char data.bin").unlink()
    assert main(["convert", str(tmp_path / "m.npz"), str(tmp_path / "p.glb"), "--character", str(tmp_path / "char.gltf")]) == 2
    err = capsys.readouterr().err
    assert "char.gltf" in err and "char data.bin" in err


@pytest.mark.parametrize("z_up", [False, True])
def test_feet_stay_where_the_motion_plants_them_on_other_legs_and_on_z(tmp_path, z_up):
    """A motion whose feet are planted (a sliding march, cleaned) onto a character with longer
    thighs and shorter shins, standing on Y or on Z: its ankles hold still on its own floor
    while the motion's do, and its mesh never goes through that floor."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "bridge"))
    from test_clean import march

    from avatar.export.character import motion_contacts
    from bridge.editing.clean import _runs, clean
    from bridge.rotations import axis_angle_to_matrix
    from characters import skinned_vertices

    m = clean(march(drift=0.05))[0]
    mixamo_character(tmp_path / "c.glb", legs=(1.25, 0.85), z_up=z_up)
    char = load_character(tmp_path / "c.glb")
    save_on_character([("march", m)], char, tmp_path / "out.glb")
    doc, binary = read_glb(tmp_path / "out.glb")
    up = np.array([0.0, 0.0, 1.0]) if z_up else np.array([0.0, 1.0, 0.0])
    floor = (char.rest_points @ up).min()
    W = [evaluate(doc, binary, 0, t) for t in range(m.num_frames)]
    contacts = motion_contacts(m)
    fade = round(0.15 * m.fps) + 1
    checked = 0
    for k, node in ((0, 8), (2, 9)):  # the ankles: joint j is node j + 1
        A = np.array([w[node][:3, 3] for w in W])
        for a, b in _runs(contacts[:, k]):
            if b - a <= 2 * fade:
                continue
            flat = A[a + fade:b - fade] - np.outer(A[a + fade:b - fade] @ up, up)
            assert np.linalg.norm(flat - flat.mean(0), axis=-1).max() < 0.002
            np.testing.assert_allclose(A[a + fade:b - fade] @ up - floor, char.world[node][:3, 3] @ up - floor, atol=0.005)
            checked += 1
    assert checked >= 3
    lowest = min((skinned_vertices(doc, binary, w) @ up).min() for w in W)
    assert lowest >= floor - 1e-4
    J = m.joints() @ (axis_angle_to_matrix(np.array([np.pi / 2, 0.0, 0.0])).T if z_up else np.eye(3))
    err = limb_errors(doc, binary, J)
    assert np.mean(err) <= 3.0  # the legs bend to the character's own proportions; the rest as the motion's


def test_what_both_held_feet_ask_alike_moves_the_hips_not_the_legs(tmp_path):
    """A cleaned march onto a character of the motion's own proportions: the feet are held on
    the character's floor, and the part of their corrections that they share (the motion's
    ankles a little higher or lower than the character's while planted) is taken by the hips,
    which turns no bone, so the legs point as the motion's do (before this, the knees bent to
    reach the floor: the legs were off by 7.4 degrees on average, 14 at the 99th percentile)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "bridge"))
    from test_clean import march

    from bridge.editing.clean import clean

    m = clean(march(drift=0.05))[0]
    mixamo_character(tmp_path / "c.glb")
    save_on_character([("march", m)], load_character(tmp_path / "c.glb"), tmp_path / "out.glb")
    doc, binary = read_glb(tmp_path / "out.glb")
    err = limb_errors(doc, binary, m.joints()).reshape(m.num_frames, -1)
    assert err[:, :4].mean() <= 3.5  # the four leg bones come first in LIMBS
    assert np.percentile(err, 99) <= 10.0


def test_a_held_foot_that_rolls_rests_its_sole_on_the_floor(tmp_path):
    """A planted march whose ankles pitch 20 degrees back and forth: while a foot is held, the
    lowest point of its mesh stays on the character's floor (it is raised exactly as far as
    the toe or heel would go through; eased over 0.1 s, it rose up to 14 mm above the floor
    around such frames), and the mesh never goes below it."""
    import sys
    from dataclasses import replace
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "bridge"))
    from test_clean import march

    from avatar.export.character import motion_contacts
    from bridge.editing.clean import _runs, clean
    from characters import main_bones, skinned_vertices

    m = clean(march(drift=0.05))[0]
    poses = m.poses.copy()
    t = np.arange(m.num_frames) / m.fps
    for j in (7, 8):
        poses[:, j, 0] += np.radians(20) * np.sin(2 * np.pi * 0.7 * t + j)
    m = replace(m, poses=poses)
    mixamo_character(tmp_path / "c.glb")
    char = load_character(tmp_path / "c.glb")
    save_on_character([("roll", m)], char, tmp_path / "out.glb")
    doc, binary = read_glb(tmp_path / "out.glb")
    V = np.array([skinned_vertices(doc, binary, evaluate(doc, binary, 0, t)) for t in range(m.num_frames)])
    floor = char.rest_points[:, 1].min()
    bone_of = main_bones(doc, binary)
    contacts, fade = motion_contacts(m), round(0.15 * m.fps) + 1
    soles = []
    for k, bones in ((0, (8, 11)), (2, (9, 12))):  # ankle and ball of each foot: joint j is node j + 1
        foot = np.isin(bone_of, bones)
        for a, b in _runs(contacts[:, k] | contacts[:, k + 1]):
            if b - a > 2 * fade:
                soles.extend(V[a + fade:b - fade][:, foot, 1].min(1) - floor)
    assert len(soles) >= 20
    assert np.max(soles) <= 0.003
    assert V[..., 1].min() >= floor - 1e-4
