"""What a real capture gets a little wrong: masks trusted by their evidence, a colour per camera
kept neutral, pose corrections saved with the avatar and written by export-poses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avatar.cli import main
from avatar.fit.refine import (BAND_WEIGHT, EVIDENCE, CameraColours, PoseCorrections, background_plate,
                               evidence_band, mask_weights, resegment)

cv2 = pytest.importorskip("cv2")


def test_a_masks_hole_and_stray_blob_are_not_trusted_but_a_real_gap_is():
    m = np.zeros((200, 200), np.uint8)
    cv2.ellipse(m, (100, 110), (45, 80), 0, 0, 360, 1, -1)  # a body
    cv2.circle(m, (100, 80), 5, 0, -1)  # a segmentation's hole
    cv2.circle(m, (185, 20), 6, 1, -1)  # a blob beside it
    cv2.ellipse(m, (100, 140), (20, 25), 0, 0, 360, 0, -1)  # a large enclosed gap: an arm on the hip leaves one
    w = mask_weights(m.astype(bool))
    assert w[80, 100] == 0.0 and w[20, 185] == 0.0
    assert w[140, 100] == 1.0  # the large gap is background to trust
    assert w[110, 100 - 45] == BAND_WEIGHT and w[110, 100 - 45 - 2] == BAND_WEIGHT  # the boundary band, both sides
    assert w[110, 80] == 1.0 and w[5, 5] == 1.0
    assert (mask_weights(np.zeros((8, 8), bool)) == 1.0).all()


def test_the_image_against_its_background_plate_mends_the_masks_edges():
    """A static camera, a textured scene and a disc that moves across it, its masks eroded or
    dilated by 2 px: the plate is the scene where frames uncovered it, unknown under the
    disc's every position and where the scene never stays the same, and the resegmented
    masks are the disc's; a right mask stays as it is."""
    rng = np.random.default_rng(0)
    H, W, F = 60, 120, 8
    scene = rng.uniform(0.2, 0.8, (H, W, 3)).astype(np.float32)
    images, masks, truth = [], [], []
    for f in range(F):
        m = np.zeros((H, W), np.uint8)
        cv2.circle(m, (15 + 10 * f, 30), 10, 1, -1)
        image = scene.copy()
        image[:, 110:] = rng.uniform(0, 1, (H, 10, 3))  # a part of the scene that never stays the same
        image[m > 0] = (0.9, 0.1, 0.1)
        images.append(image)
        truth.append(m > 0)
        wrong = cv2.erode if f % 2 else cv2.dilate
        masks.append(wrong(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0)
    plate, known = background_plate(np.stack(images), np.stack(masks))
    assert known[30, 45] and known[20:41, 5:100].mean() > 0.8 and np.allclose(plate[known], scene[known])
    assert not known[:, 110:].any()
    always = np.logical_and.reduce([cv2.dilate(t.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0 for t in truth])
    assert not known[always].any()
    band = evidence_band(masks[3])
    assert not band[30, 45] and band[30, 45 + 8 - EVIDENCE]  # the eroded disc's centre, and near its edge
    for f in range(F):
        mended = resegment(images[f], masks[f], plate, known)
        off_before, off_after = (masks[f] != truth[f]).sum(), (mended != truth[f]).sum()
        assert off_before > 40 and off_after <= (known == 0)[masks[f] != truth[f]].sum() < off_before, f
        assert np.array_equal(resegment(images[f], truth[f], plate, known), truth[f])


def test_camera_colours_are_neutral_over_the_cameras_and_leave_the_background():
    colours = CameraColours(4)
    with torch.no_grad():
        colours.log_gains.copy_(torch.randn(4, 3))
        colours.biases.copy_(torch.randn(4, 3) * 0.1)
    alpha = torch.zeros(4, 5, 6)
    alpha[:, 2:, :] = 1.0
    bg = torch.tensor([0.2, 0.5, 0.9])
    img = torch.where(alpha[..., None] > 0, torch.rand(4, 5, 6, 3), bg)  # a figure over the background
    seen = colours.apply(img, alpha, [0, 1, 2, 3], bg)
    torch.testing.assert_close(seen[:, :2], img[:, :2])  # the background: untouched
    assert (seen[:, 2:] - img[:, 2:]).abs().max() > 0.01  # the figure: as each camera sees it
    gains = torch.exp(colours.log_gains - colours.log_gains.mean(0))
    torch.testing.assert_close(torch.log(gains).mean(0), torch.zeros(3), atol=1e-6, rtol=0)
    torch.testing.assert_close((colours.biases - colours.biases.mean(0)).mean(0), torch.zeros(3), atol=1e-7, rtol=0)


def test_pose_corrections_start_at_the_given_poses():
    c = PoseCorrections(3)
    poses, trans = torch.randn(24, 3), torch.randn(3)
    p, t = c.apply(poses, trans, 1)
    torch.testing.assert_close(p, poses)
    torch.testing.assert_close(t, trans)
    assert float(c.prior(1).detach()) == 0.0
    with torch.no_grad():
        c.shifts[:, 0] = 0.02  # one TRANS_SIGMA on one axis of three, in every frame
    assert abs(float(c.prior(1).detach()) - 1 / 3) < 1e-6


def test_pose_corrections_teach_neighbouring_frames_in_the_captures_order():
    """A frame's loss moves its own correction most, its neighbours' in the capture's order
    (frame numbers, not positions in the list) less, and far frames hardly at all; what apply gives
    is what refined saves."""
    order = [40, 0, 10, 30, 20, 50, 60, 70, 80, 90]  # the second entry is the capture's first frame
    c = PoseCorrections(len(order), order)
    poses, trans = torch.zeros(24, 3), torch.zeros(3)
    p, t = c.apply(poses, trans, 1)  # frame 0 of the capture
    (p[5, 0] + t[1]).backward()
    moved = c.rotations.grad[:, 5, 0]
    assert moved[1] > moved[2] > moved[4] > 0  # frames 0, 10, 20
    assert moved[9] < 1e-3 * moved[1]  # frame 90
    with torch.no_grad():
        c.rotations.normal_(0.0, 0.05)
        c.shifts.normal_(0.0, 0.02)
    refined, shifted = c.refined(np.zeros((10, 24, 3)), np.zeros((10, 3)))
    for f in range(10):
        p, t = c.apply(poses, trans, f)
        np.testing.assert_allclose(refined[f], p.detach().numpy(), atol=1e-6)
        np.testing.assert_allclose(shifted[f], t.detach().numpy(), atol=1e-6)


def test_fit_saves_refined_poses_and_export_poses_writes_them(tmp_path, capsys):
    from avatar.capture.synth import write_synthetic
    from avatar.demo import procedural_walk
    from bridge.formats import load_motion

    root = tmp_path / "subject"
    write_synthetic(root, procedural_walk(seconds=0.4, fps=15.0), cameras=2, size=64, frames=2, progress=False)
    out = tmp_path / "a.pt"
    assert main(["fit", str(root), "--out", str(out), "--iters", "12", "--gaussians", "500", "--camera-colours"]) == 0
    assert main(["export-poses", str(out), str(tmp_path / "refined.npz"), "--fps", "15"]) == 0
    assert "2 refined frames" in capsys.readouterr().out
    m = load_motion(tmp_path / "refined.npz")
    assert m.num_frames == 2 and m.fps == 15.0
    from avatar.fit.train import load_avatar

    model = load_avatar(out)
    moved = np.abs(model.refined_poses - model.training_poses).max()
    assert 0 < moved < 0.2  # corrected a little, from where the fit was given
    plain = tmp_path / "b.pt"
    assert main(["fit", str(root), "--out", str(plain), "--iters", "2", "--gaussians", "500", "--no-refine-poses",
                 "--no-camera-colours", "--no-robust-masks"]) == 0
    assert main(["export-poses", str(plain), str(tmp_path / "none.npz")]) == 2
    assert "no refined poses" in capsys.readouterr().err


def test_camera_poses_move_what_one_camera_sees_and_not_all_together():
    from avatar.fit.refine import CameraPoses

    poses = CameraPoses(3)
    views = torch.eye(4).expand(2, 4, 4).clone()
    views[:, 2, 3] = 3.0
    points = torch.cat([torch.randn(10, 3), torch.ones(10, 1)], 1)
    torch.testing.assert_close(poses.apply(views, [1, 2]), views)
    with torch.no_grad():
        poses.shifts.copy_(torch.tensor([0.01, 0.0, 0.0]).expand(3, 3))  # all cameras alike: nothing
    torch.testing.assert_close(poses.apply(views, [0, 2]), views)
    with torch.no_grad():
        poses.shifts.zero_()
        poses.shifts[0, 2] = 0.006
    corrected = poses.apply(views, [0, 1])
    moved = points @ corrected[0].T - points @ views[0].T  # camera 0 sees the world 4 mm farther
    torch.testing.assert_close(moved[:, :3], torch.tensor([0.0, 0.0, 0.004]).expand(10, 3))
    torch.testing.assert_close((points @ corrected[1].T - points @ views[1].T)[:, :3],
                               torch.tensor([0.0, 0.0, -0.002]).expand(10, 3))


def test_a_fit_refining_cameras_learns_them_and_resumes(tmp_path):
    from avatar.capture.data import load_zju
    from avatar.capture.synth import write_synthetic
    from avatar.demo import procedural_walk
    from avatar.body import BodyModel
    from avatar.fit.train import fit

    body = BodyModel.default()
    root = tmp_path / "subject"
    write_synthetic(root, procedural_walk(seconds=0.4, fps=15.0), cameras=2, size=48, frames=2, progress=False)
    ds = load_zju(root, pelvis=body.arrays["rest_joints"][0])
    out = tmp_path / "a.pt"
    fit(ds, body, out, iterations=4, num_gaussians=400, progress=False, refine_cameras=True, checkpoint_every=2)
    state = torch.load(out, weights_only=True)
    assert set(state["camera_poses"]) == {"rotations", "shifts"} and state["camera_poses"]["shifts"].abs().sum() > 0
    fit(ds, body, out, iterations=6, num_gaussians=400, progress=False, refine_cameras=True, resume=True)


def test_pose_corrections_learn_only_when_asked(tmp_path):
    from avatar.body import BodyModel
    from avatar.capture.data import load_zju
    from avatar.capture.synth import write_synthetic
    from avatar.demo import procedural_walk
    from avatar.fit.train import fit, load_avatar

    body = BodyModel.default()
    root = tmp_path / "subject"
    write_synthetic(root, procedural_walk(seconds=0.4, fps=15.0), cameras=2, size=48, frames=2, progress=False)
    ds = load_zju(root, pelvis=body.arrays["rest_joints"][0])
    fit(ds, body, tmp_path / "on.pt", iterations=6, num_gaussians=400, progress=False)
    model = load_avatar(tmp_path / "on.pt")
    assert np.abs(model.refined_poses - model.training_poses).max() > 0.0  # from the first iteration
    fit(ds, body, tmp_path / "off.pt", iterations=6, num_gaussians=400, progress=False, refine_poses=False)
    assert load_avatar(tmp_path / "off.pt").refined_poses is None
