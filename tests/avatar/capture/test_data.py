"""Synthetic multi-view data and the two dataset layouts that fitting reads."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from avatar.body.model import BodyModel
from avatar.capture.data import DatasetError, load_arah, load_dataset, load_zju
from avatar.demo import procedural_walk
from avatar.capture.synth import write_synthetic

cv2 = pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def body():
    return BodyModel.default()


@pytest.fixture(scope="module")
def zju(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "subject"
    write_synthetic(root, procedural_walk(seconds=0.2, fps=15.0), cameras=3, size=48, frames=3,
                    clothing=False, progress=False)
    return root


def project(cam, points):
    pc = points @ cam.viewmat[:3, :3].T + cam.viewmat[:3, 3]
    uv = pc[:, :2] / pc[:, 2:] * [cam.K[0, 0], cam.K[1, 1]] + cam.K[:2, 2]
    return uv


def test_zju_round_trip(zju, body):
    ds = load_zju(zju, pelvis=body.arrays["rest_joints"][0])
    assert len(ds.cameras) == 3 and ds.frames == [0, 1, 2] and ds.poses.shape == (3, 24, 3)
    # the loaded SMPL parameters pose our body onto the vertices that were rendered
    out = body.forward(torch.from_numpy(ds.poses).float(), torch.from_numpy(ds.trans).float())
    for t in range(3):
        verts = np.load(zju / "vertices" / f"{t}.npy")
        np.testing.assert_allclose(out.vertices[t].numpy(), verts, atol=1e-4)
        # and the cameras put them inside the masks
        for c, cam in enumerate(ds.cameras):
            img, mask = ds.load(c, t)
            assert img.shape == (48, 48, 3) and mask.dtype == bool and 0.02 < mask.mean() < 0.6
            uv = np.floor(project(cam, verts)).astype(int)
            assert ((uv >= 0) & (uv < 48)).all()
            # every vertex lands in the mask or on its edge (silhouette vertices, sub-pixel fingers)
            gap = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
            assert gap[uv[:, 1], uv[:, 0]].max() <= 2.5
            assert mask[uv[:, 1], uv[:, 0]].mean() > 0.6
            assert (img[~mask] == 0).all()  # background replaced


def test_zju_resizing_and_selection(zju, body):
    ds = load_zju(zju, pelvis=body.arrays["rest_joints"][0], cameras=[2], frames=[1], size=24)
    img, mask = ds.load(0, 0)
    assert img.shape == (24, 24, 3) and ds.cameras[0].name == "Camera_B3"
    assert ds.cameras[0].K[0, 2] == pytest.approx(12.0)
    with pytest.raises(DatasetError, match=r"cameras \[6\] not in the dataset \(it has cameras 1 to 3"):
        load_zju(zju, pelvis=np.zeros(3), cameras=[5])


def test_arah_layout(tmp_path, zju, body):
    from avatar.export import save_arah_sequence
    from bridge.motion import Motion

    zds = load_zju(zju, pelvis=body.arrays["rest_joints"][0])
    root = tmp_path / "arah"
    save_arah_sequence(Motion(poses=zds.poses, trans=zds.trans, fps=15.0), body, root)
    cams = {"all_cam_names": ["1", "2"]}
    for c in range(2):
        cam = zds.cameras[c]
        cams[str(c + 1)] = {"K": cam.K.tolist(), "D": [0.0] * 5, "R": cam.viewmat[:3, :3].tolist(),
                            "T": cam.viewmat[:3, 3:].tolist()}
        (root / str(c + 1)).mkdir()
        for t in range(3):
            shutil.copy(zds.images[(c, t)][0], root / str(c + 1) / f"{t:06d}.jpg")
            shutil.copy(zds.images[(c, t)][1], root / str(c + 1) / f"{t:06d}.png")
    (root / "cam_params.json").write_text(json.dumps(cams))
    ds = load_dataset(root, pelvis=np.zeros(3))
    assert ds.layout == "arah" and [c.name for c in ds.cameras] == ["1", "2"]
    np.testing.assert_allclose(ds.poses, zds.poses, atol=1e-6)
    np.testing.assert_allclose(ds.trans, zds.trans, atol=1e-6)
    img, mask = ds.load(1, 2)
    np.testing.assert_array_equal(mask, zds.load(1, 2)[1])
    with pytest.raises(DatasetError, match="frames \\[7\\] not in the dataset"):
        load_arah(root, frames=[7])


def test_bad_datasets(tmp_path, zju):
    with pytest.raises(DatasetError, match="neither ZJU-MoCap"):
        load_dataset(tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(zju, broken)
    (broken / "mask_cihp" / "Camera_B2" / "000001.png").unlink()
    with pytest.raises(DatasetError, match=r"Camera_B2/000001.png: missing \(frame 1, camera 2\)"):
        load_zju(broken, pelvis=np.zeros(3))
    shutil.copy(broken / "mask_cihp" / "Camera_B1" / "000001.png", broken / "mask_cihp" / "Camera_B2" / "000001.png")
    cv2.imwrite(str(broken / "mask_cihp" / "Camera_B1" / "000000.png"), np.zeros((10, 10), np.uint8))
    ds = load_zju(broken, pelvis=np.zeros(3))
    with pytest.raises(DatasetError, match="mask is 10x10, its image 48x48"):
        ds.load(0, 0)
    annots = np.load(broken / "annots.npy", allow_pickle=True).item()
    annots["cams"]["K"] = annots["cams"]["K"][:2]
    np.save(broken / "annots.npy", annots)
    with pytest.raises(DatasetError, match="cams has 2 K, 3 D, 3 R, 3 T"):
        load_zju(broken, pelvis=np.zeros(3))


def test_synth_refuses_a_folder_holding_other_files(tmp_path):
    from bridge.errors import OutputError

    (tmp_path / "keep.txt").write_text("keep")
    with pytest.raises(OutputError, match="did not write"):
        write_synthetic(tmp_path, procedural_walk(seconds=0.2), frames=1, progress=False)
    assert [p.name for p in tmp_path.iterdir()] == ["keep.txt"]
