"""Fitting a Gaussian avatar on tiny synthetic data: it learns, it checkpoints, it resumes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avatar.body.model import BodyModel
from avatar.cli import main
from avatar.capture.data import load_zju
from avatar.demo import procedural_walk
from avatar.fit.train import MODELS, export_ply, fit, load_avatar, mean_psnr, render
from avatar.model.avatar import GaussianAvatarModel
from avatar.capture.synth import write_synthetic

pytest.importorskip("cv2")


@pytest.fixture(scope="module")
def body():
    return BodyModel.default()


@pytest.fixture(scope="module")
def data(tmp_path_factory, body):
    root = tmp_path_factory.mktemp("fit") / "subject"
    write_synthetic(root, procedural_walk(seconds=0.4, fps=15.0), cameras=2, size=64, frames=2, progress=False)
    return root, load_zju(root, pelvis=body.arrays["rest_joints"][0])


@pytest.mark.parametrize("kind", ["lean", "3dgs-avatar"])
def test_gaussian_lbs_matches_body_lbs_at_vertices(body, kind):
    model = MODELS[kind](body, num_gaussians=200, num_frames=1)
    idx = torch.arange(0, body.num_vertices, body.num_vertices // 200)[:200]
    with torch.no_grad():
        model.xyz.copy_(body.v_template[idx])
    if kind == "lean":
        with torch.no_grad():
            model.skin_logits.copy_(torch.log(body.weights[idx].clamp(min=1e-12)))
    else:
        class BodyWeights(torch.nn.Module):  # the body's own weights at those vertices
            def forward(self, x):
                return body.weights[idx]

        model.skinning = BodyWeights()
    poses = torch.randn(24, 3, generator=torch.Generator().manual_seed(0)) * 0.4
    trans = torch.tensor([0.2, -0.1, 0.3])
    posed = model.pose(poses, trans, 0, non_rigid=False)
    ref = body.forward(poses[None], trans[None]).vertices[0, idx]
    torch.testing.assert_close(posed["means"], ref, atol=1e-5, rtol=0)


def test_lean_skinning_starts_as_the_bodys(body):
    """Gaussians sampled on the surface start with the body's weights blended at their point."""
    model = MODELS["lean"](body, num_gaussians=500, num_frames=1)
    w = model.skinning_weights().detach()
    torch.testing.assert_close(w.sum(-1), torch.ones(500))
    d = torch.cdist(model.xyz.detach(), body.v_template)
    near = d.min(1).values < 3e-3  # samples close to a vertex carry about its weights
    assert near.sum() > 5
    err = (w[near] - body.weights[d[near].argmin(1)]).abs().sum(-1)
    assert float(err.median()) < 0.15


def test_pose_dropout_acts_in_training_steps_only(body):
    """With pose-code dropout, a training step (grad on) may deform as for the rest pose; a
    render (no grad) always uses the frame's own pose code."""
    torch.manual_seed(0)
    model = GaussianAvatarModel(body, num_gaussians=200, pose_dropout=0.5)
    torch.nn.init.normal_(model.non_rigid[-1].weight, std=0.1)  # a deformer that depends on the pose
    poses = torch.zeros(24, 3)
    poses[16, 2] = 1.0

    def offsets(**kw):
        return model.pose(poses, torch.zeros(3), **kw)["means"] - model.pose(poses, torch.zeros(3), non_rigid=False)["means"]

    with torch.no_grad():
        seen = offsets()
        assert all(torch.equal(seen, offsets()) for _ in range(5))
    trained = [offsets().detach() for _ in range(20)]
    assert any(not torch.allclose(t, seen) for t in trained)  # some steps drop the code
    assert any(torch.allclose(t, seen) for t in trained)  # and some keep it
    with pytest.raises(ValueError, match="pose_dropout"):
        GaussianAvatarModel(body, num_gaussians=10, pose_dropout=1.0)


def test_subject_box_and_crop_batch(data):
    from avatar.fit.train import TrainingViews, subject_box

    mask = np.zeros((40, 60), bool)
    mask[10:20, 30:35] = True
    assert subject_box(mask, margin=0.0) == (26, 6, 39, 24)
    assert subject_box(np.zeros((4, 5), bool)) == (0, 0, 5, 4)
    _, ds = data
    views = TrainingViews(ds)
    targets, masks, Vs, Ks, W, H, trust = views.batch([0, 1], 0)
    assert trust is None  # trust maps only with robust_masks
    assert targets.shape == (2, H, W, 3) and masks.shape == (2, H, W)
    for k, c in enumerate([0, 1]):
        full, fmask = ds.load(c, 0)
        assert fmask.sum() == masks[k].sum()  # the crop holds the whole subject
        x0, y0 = int(ds.cameras[c].K[0, 2] - Ks[k, 0, 2]), int(ds.cameras[c].K[1, 2] - Ks[k, 1, 2])
        assert np.array_equal(full[y0:y0 + H, x0:x0 + W], targets[k].numpy())


@pytest.mark.parametrize("kind", ["lean", "3dgs-avatar"])
def test_tiny_fit_learns_checkpoints_and_resumes(tmp_path, data, body, kind):
    root, ds = data
    before = mean_psnr(GaussianAvatarModel(body, 3000, 2), ds, [0, 1], [0, 1])
    out = tmp_path / "avatar.pt"
    fit(ds, body, out, iterations=60, num_gaussians=3000, checkpoint_every=30, progress=False, model=kind)
    model = load_avatar(out)
    assert model.KIND == kind and len(model.curve) == 60
    fit(ds, body, out, iterations=100, num_gaussians=3000, checkpoint_every=30, resume=True, progress=False,
        model=kind)
    model = load_avatar(out)
    assert [c[0] for c in model.curve] == list(range(100))  # continued from 60, not restarted
    after = mean_psnr(model, ds, [0, 1], [0, 1])
    assert after >= before + 5.0, (before, after)
    # the checkpoint reproduces the model exactly
    with torch.no_grad():
        a = render(model, ds, 0, 1)[0]
        b = render(load_avatar(out), ds, 0, 1)[0]
    assert torch.equal(a, b)
    n = model.num_gaussians
    assert n != 3000  # densification cloned, split and pruned Gaussians
    ply = tmp_path / "avatar.ply"
    export_ply(model, ply, frame=1)
    head = ply.read_bytes()[:1000].split(b"end_header\n")[0].decode()
    assert f"element vertex {n}" in head and "property float rot_3" in head and "f_dc_2" in head
    assert ply.stat().st_size == len(head) + len("end_header\n") + n * 17 * 4


def test_fit_eval_export_verbs(tmp_path, data, capsys):
    root, _ = data
    out = tmp_path / "a.pt"
    args = ["fit", str(root), "--out", str(out), "--iters", "5", "--size", "32", "--gaussians", "1000",
            "--dssim", "0.2"]
    assert main(args + ["--train-cams", "0,1"]) == 2
    assert "cameras [0] not in the dataset (it has cameras 1 to 2" in capsys.readouterr().err
    assert main(args + ["--train-cams", "1"]) == 0
    assert (tmp_path / "a.pt.curve.png").exists()
    capsys.readouterr()
    assert main(["eval", str(out), str(root), "--cams", "2", "--size", "32", "--save", str(tmp_path / "ev")]) == 0
    import json

    r = json.loads(capsys.readouterr().out)
    assert r["views"] == 2 and 0 < r["ssim"] <= 1 and r["psnr"] > 5
    assert len(list((tmp_path / "ev").glob("*.png"))) == 2
    assert main(["export-ply", str(out), str(tmp_path / "a.ply")]) == 0
    assert main(["export-ply", str(out), str(tmp_path / "a.ply"), "--frame", "9"]) == 2
    assert main(["fit", str(tmp_path), "--out", str(out)]) == 2
    assert "neither ZJU-MoCap" in capsys.readouterr().err
    assert main(["render", str(root / "params" / "0.npy"), "--avatar", str(tmp_path / "none.pt"),
                 "--out", str(tmp_path / "x.mp4")]) == 2


def test_density_control_keeps_optimizer_in_step(body):
    from avatar.fit.densify import DensityControl

    model = GaussianAvatarModel(body, 500, 1)
    opt = torch.optim.Adam([model.xyz, model.log_scales, model.quats, model.opacity_logits, model.features])
    (model.xyz.sum() + model.log_scales.sum() + model.quats.sum() + model.opacity_logits.sum()
     + model.features.sum()).backward()
    opt.step()
    dc = DensityControl(model, iterations=100)
    dc.grad_sum[:50] = 1.0  # 50 Gaussians with a large screen-space gradient
    dc.count[:] = 1
    with torch.no_grad():
        model.opacity_logits[450:] = -10.0  # 50 nearly transparent ones
        model.log_scales[:25] += 3.0  # 25 of the growing ones are large: split, not cloned
    dc.step(10, opt)
    # 25 clones added, 25 large ones replaced by 2 each, 50 pruned
    assert model.num_gaussians == 500 + 25 + 25 - 50
    for group in opt.param_groups:
        for p in group["params"]:
            st = opt.state[p]
            assert st["exp_avg"].shape == p.shape and st["exp_avg_sq"].shape == p.shape


def test_avatar_files_old_and_broken(tmp_path, data, body, capsys):
    """Files from before the lean model load as the 3DGS-Avatar-style model; damaged ones,
    foreign ones and pickles are refused with one line and exit 2."""
    root, ds = data
    out = tmp_path / "old.pt"
    fit(ds, body, out, iterations=2, num_gaussians=500, progress=False, model="3dgs-avatar", densify=False)
    state = torch.load(out, weights_only=True)
    del state["config"]["model"]
    torch.save(state, out)
    assert load_avatar(out).KIND == "3dgs-avatar"
    cases = {}
    bad = {k: v for k, v in state.items()}
    bad["model"] = dict(state["model"], xyz=torch.full_like(state["model"]["xyz"], float("nan")))
    cases["nan.pt"] = (bad, "NaN")
    bad = dict(state, model={k: v for k, v in state["model"].items() if k != "quats"})
    cases["missing.pt"] = (bad, "do not fit")
    bad = dict(state, model=dict(state["model"], quats=torch.zeros(3, 4)))
    cases["shape.pt"] = (bad, "do not fit")
    bad = dict(state, config=dict(state["config"], model="nerf"))
    cases["kind.pt"] = (bad, "unknown avatar model")
    cases["foreign.pt"] = ({"weights": torch.zeros(3)}, "not an avatar")
    for name, (obj, message) in cases.items():
        torch.save(obj, tmp_path / name)
    (tmp_path / "cut.pt").write_bytes(out.read_bytes()[:500])
    cases["cut.pt"] = (None, "not an avatar")

    class Evil:
        def __reduce__(self):
            return (print, ("ran code",))

    torch.save({"config": {}, "model": {"xyz": Evil()}}, tmp_path / "evil.pt")
    cases["evil.pt"] = (None, "not an avatar")
    for name, (_, message) in cases.items():
        assert main(["export-ply", str(tmp_path / name), str(tmp_path / "x.ply")]) == 2, name
        err = capsys.readouterr().err
        assert message in err and "weights_only=False" not in err and "Traceback" not in err, (name, err)
    assert "ran code" not in capsys.readouterr().out
    assert not (tmp_path / "x.ply").exists()


@pytest.mark.parametrize("signum", [15, 1])
def test_fit_checkpoints_and_exits_cleanly_on_sigterm_and_sighup(tmp_path, data, signum):
    import os
    import re
    import subprocess
    import sys
    import time

    root, _ = data
    out = tmp_path / "a.pt"
    proc = subprocess.Popen([sys.executable, "-m", "avatar.cli", "fit", str(root), "--out", str(out), "--iters",
                             "100000", "--size", "32", "--gaussians", "500"],
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    seen = ""
    deadline = time.time() + 120
    while not re.search(r"[1-9]\d*/100000", seen) and time.time() < deadline:  # iterations are done
        seen += os.read(proc.stderr.fileno(), 4096).decode(errors="replace")
    os.kill(proc.pid, signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signum
    assert "Traceback" not in err and f"signal {signum}" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pt"]  # no temporaries
    state = torch.load(out, weights_only=True)
    assert 0 < state["iteration"] == len(state["curve"])
    assert main(["fit", str(root), "--out", str(out), "--iters", str(state["iteration"]), "--size", "32",
                 "--gaussians", "500", "--resume"]) == 2  # nothing left to do is said, not ignored


def test_render_leaves_nothing_on_sigterm(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-m", "avatar.cli", "demo", "--out", str(tmp_path / "walk.mp4"),
                             "--size", "64", "--gaussians", "2000", "--fps", "200"],
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    seen = ""
    deadline = time.time() + 120
    while "frame/s" not in seen and time.time() < deadline:
        seen += os.read(proc.stderr.fileno(), 4096).decode(errors="replace")
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_fit_and_eval_user_errors_exit_2_before_any_work(tmp_path, data, capsys):
    root, _ = data
    annots = (root / "annots.npy").read_bytes()
    (tmp_path / "folder").mkdir()
    cases = [
        (["fit", str(root), "--out", str(tmp_path / "a.pt"), "--frames", "0:4:0"], "step must be at least 1"),
        (["fit", str(root), "--out", str(tmp_path / "folder")], "is a folder"),
        (["fit", str(root), "--out", str(root / "annots.npy")], "is the input"),
        (["fit", str(root), "--out", str(tmp_path / "a.pt"), "--size", "100000"], "16 to 8192"),
        (["fit", str(root), "--out", str(tmp_path / "a.pt"), "--gaussians", "2000000000"], "GiB"),
        (["eval", str(tmp_path / "none.pt"), str(root)], "no such avatar file"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (argv, err)
    for argv in (["fit", str(root), "--out", "a.pt", "--dssim", "nan"], ["fit", str(root), "--out", "a.pt", "--dssim", "-5"],
                 ["convert", "a.npy", "b.bvh", "--fps", "inf"], ["convert", "a.npy", "b.bvh", "--fps", "1e9"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2, argv
    assert (root / "annots.npy").read_bytes() == annots and not (tmp_path / "a.pt").exists()


def test_lean_avatars_from_before_highlights_load_and_render_without_them(tmp_path, data, body):
    from avatar.fit.train import FittedAvatar

    _, ds = data
    out = tmp_path / "lean.pt"
    fit(ds, body, out, iterations=2, num_gaussians=500, progress=False)
    state = torch.load(out, weights_only=True)
    assert "spec_logits" in state["model"]
    for key in ("spec_logits", "lobe_dirs", "lobe_log_sharpness", "lobe_log_amps"):
        del state["model"][key]
    torch.save(state, out)
    model = load_avatar(out)
    assert model.spec_logits is None and model.light_sh is not None
    poses, trans, eye = torch.from_numpy(ds.poses[0]).float(), torch.from_numpy(ds.trans[0]).float(), torch.ones(3)
    _, _, colors, _ = FittedAvatar(model).frame(poses, trans, eye)
    with torch.no_grad():
        torch.testing.assert_close(colors, model.colors(model.pose(poses, trans), eye[None])[0], atol=2e-3, rtol=0)


def test_higher_sh_degrees_fit_save_and_render(tmp_path, data, body):
    """SH degree 2 (model option sh_degree): view-dependent colours of the SH basis up to
    degree 2, saved and loaded with the avatar, and rendered through torch (the posing kernel
    holds degree 1 at most)."""
    from avatar.fit.train import FittedAvatar
    from avatar.model.common import sh_view_colors

    _, ds = data
    out = tmp_path / "sh2.pt"
    fit(ds, body, out, iterations=4, num_gaussians=500, progress=False, model_options={"sh_degree": 2})
    model = load_avatar(out)
    assert model.sh_rest.shape[1:] == (8, 3) and model.poser() is None
    with torch.no_grad():
        model.sh_rest.normal_(0.0, 0.3)
        poses, trans = torch.from_numpy(ds.poses[0]).float(), torch.from_numpy(ds.trans[0]).float()
        p = model.pose(poses, trans)
        eye = torch.tensor([[0.5, 1.0, 3.0]])
        expected = sh_view_colors(torch.cat([model.sh_dc, model.sh_rest], 1), p["means"], p["M"], eye)
        expected = expected * model.irradiance(p["M"])[None] + model.specular(p, eye)
        torch.testing.assert_close(model.colors(p, eye), expected)
        means, _, colors, _ = FittedAvatar(model).frame(poses, trans, eye[0])
        torch.testing.assert_close(colors, expected[0])
    with pytest.raises(ValueError, match="sh_degree"):
        MODELS["lean"](body, 10, sh_degree=4)
