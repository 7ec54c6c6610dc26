"""Fitting quality and speed on synthetic data: an easy protocol and a hard one. Decide by the hard one.

Both render a subject with `avatar.capture.synth` at 512² (about 70 % of the frame's height,
stripes, checks and a small print, Lambert shading under a light fixed in the world) from 8
cameras on a ring at 3 m, fit the avatar on 4 of them and 30 frames, and evaluate at 512²
(masked PSNR / SSIM, full image, subject box) on

- held-out views: the training frames (every third) from the other 4 ring cameras;
- held-out frames: 10 more frames of the training capture, from those cameras;
- unseen motion: real-motion-like data the avatar never saw, MDM's "A person throws a ball"
  (`../shared/fixtures`, through our IK), 10 frames spread over each motion (skipped without
  ../shared).

easy (the first protocol; it mirrors our own model):
  the subject is the fitting template (the default body), it walks on the spot, the light is
  above and in front, the unseen motion (sample 0) is seen from the held-out ring cameras.
hard (issue #17):
  - the subject is another body than the template: an Anny phenotype (HARD_PHENOTYPE, built
    by avatar/body/assets/build_default_body.py; needs anny once, then cached in DIR:
    `pip install --no-deps anny==0.6.2 safetensors pyyaml pillow requests`, since a plain
    install may replace the CPU torch with a CUDA build) with its own clothing offset; the fit gets its exact body file, as after a good
    SMPL fit of a real capture;
  - a light low from the side (HARD_LIGHT), so shading changes as limbs turn;
  - training on key poses and random poses within joint limits, facing random directions
    (`avatar.capture.poses`), not a walk;
  - unseen motions: two MDM samples, seen from 4 cameras that are not on the training ring's
    azimuths or height (22.5° off, 0.9 m higher);
  - JPEG at quality 90;
  - both camera layouts: training cameras evenly spaced (1,3,5,7 of 8: `even`) and on one half
    of the ring (1-4: `half`, evaluated on 5-8).

real (issue #32): what a real rig gives. The hard protocol's subject, light and poses, with
  white Blinn-Phong highlights (REAL_SPECULAR) in every render, and a training copy of the
  capture (`real_capture`) that has
  - a colour response per camera (gain 0.85-1.15 and gamma 0.9-1.1 per channel) and sensor
    noise (sigma 2/255), saved again as JPEG;
  - masks off by 1-2 px at the boundary (eroded or dilated, per image), a hole in one mask in
    eight and a blob beside the body in one in eight;
  - the poses given to the fit off by about 3 degrees per joint, smoothly over time, the root
    by about 1.5 cm and 1 degree;
  - cameras off by about 0.3 degrees and 5 mm.
  The fit is judged on exact renders: held-out views and frames of the clean capture (exact
  poses, cameras and images) and unseen motion. `--protocol real` fits both the clean capture
  ("real-clean") and its corrupted copy ("real") and prints `real_gap` lines, clean minus
  corrupted, for every split.

Prints JSON lines: per fit its wall time and it/s; per (protocol, layout, split) the metrics;
then `gap` lines, easy minus hard for each split of the `even` layout.

Run: python benchmarks/fit.py --data DIR [--protocol easy hard] [--layout even half] [--model lean]
         [--iters N] [--train-cams 1] [--tag NAME] [--model-option key=value ...] [--loss-weight name=value]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "fixtures" / "mdm_humanml3d_results.npy"
HARD_PHENOTYPE = {"gender": 0.1, "age": 0.6, "weight": 0.75, "height": 0.45, "muscle": 0.35, "proportions": 0.35}
HARD_LIGHT, HARD_AMBIENT = (-0.75, 0.45, 0.35), 0.25
LAYOUTS = {"even": ([0, 2, 4, 6], [1, 3, 5, 7]), "half": ([0, 1, 2, 3], [4, 5, 6, 7])}
UNSEEN = {"easy": [(0, 0)], "hard": [(0, 0), (5, 1)], "real": [(0, 0), (5, 1)]}  # MDM (sample, repetition)
REAL_SPECULAR = 0.35


def hard_body(folder: Path):
    """The hard protocol's subject, built from Anny once and kept in `folder`."""
    from avatar.body import BodyModel

    path = folder / "hard_body.npz"
    if not path.exists():
        import importlib.util

        spec = importlib.util.spec_from_file_location("build_body", ROOT / "avatar/body/assets/build_default_body.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        mod.build_body(HARD_PHENOTYPE).save(path)
    return BodyModel.from_smpl(path), str(path)


def protocol_data(folder: Path, protocol: str, body):
    """Write (unless present) and list the protocol's captures: {"train": root, "frames": root,
    "unseen": [roots]}, each a ZJU-layout folder."""
    from avatar.capture.poses import key_and_random_poses
    from avatar.capture.synth import write_synthetic
    from avatar.demo import procedural_walk
    from bridge.formats import load_motion

    hard = protocol in ("hard", "real")
    look = dict(light=HARD_LIGHT, ambient=HARD_AMBIENT, quality=90) if hard else {}
    if protocol == "real":
        look["specular"] = REAL_SPECULAR
    root = folder / protocol
    root.mkdir(parents=True, exist_ok=True)
    subject = root / "subject"
    if not subject.exists():
        motion = key_and_random_poses(40, seed=1) if hard else procedural_walk(seconds=40 / 15, fps=15.0)
        write_synthetic(subject, motion, cameras=8, size=512, frames=40, progress=False, body=body, **look)
    unseen = []
    if SHARED.exists():
        for s, r in UNSEEN[protocol]:
            out = root / f"unseen_s{s}_r{r}"
            if not out.exists():
                m = load_motion(SHARED, sample=s, repetition=r, rest_joints=body.arrays["rest_joints"])
                m = m.resample(m.fps * 9.5 / (m.num_frames - 1))  # 10 frames over the whole motion
                cams = dict(cameras=4, azimuth=22.5, camera_height=1.2) if hard else dict(cameras=8)
                write_synthetic(out, m, size=512, frames=10, progress=False, body=body, **cams, **look)
            unseen.append(out)
    return subject, unseen


def _smooth_noise(rng, shape, sigma_frames: float, scale: float) -> np.ndarray:
    """Noise over frames (axis 0) low-passed by a Gaussian of `sigma_frames`, rescaled to a
    standard deviation of `scale`: an error that drifts over time, as a per-frame fit's does."""
    from scipy.ndimage import gaussian_filter1d

    x = gaussian_filter1d(rng.normal(size=shape), sigma_frames, axis=0, mode="nearest")
    return x * (scale / max(float(x.std()), 1e-12))


def real_capture(clean: Path, out: Path, seed: int = 0) -> Path:
    """A copy of the ZJU-layout capture `clean` with what a real rig gives (the module
    docstring's list): colour per camera and noise, wrong masks, poses and cameras a little off.
    Written once; the exact capture is left as it is, to judge on."""
    import shutil

    import cv2

    from bridge.rotations import axis_angle_to_matrix, matrix_to_axis_angle

    if out.exists():
        return out
    rng = np.random.default_rng(seed)
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(clean, tmp)
    annots = np.load(tmp / "annots.npy", allow_pickle=True).item()
    cams = annots["cams"]
    for c in range(len(cams["K"])):
        gain, gamma = rng.uniform(0.85, 1.15, 3), rng.uniform(0.9, 1.1, 3)
        for path in sorted((tmp / f"Camera_B{c + 1}").glob("*.jpg")):
            rgb = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB).astype(np.float64) / 255
            rgb = np.clip(gain * rgb**gamma + rng.normal(0, 2 / 255, rgb.shape), 0, 1)
            cv2.imwrite(str(path), cv2.cvtColor((rgb * 255 + 0.5).astype(np.uint8), cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_JPEG_QUALITY, 90])
        for path in sorted((tmp / "mask_cihp" / f"Camera_B{c + 1}").glob("*.png")):
            m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(rng.integers(1, 3)) + 1,) * 2)
            m = cv2.dilate(m, k) if rng.random() < 0.5 else cv2.erode(m, k)
            ys, xs = np.nonzero(m)
            if len(xs) and rng.random() < 1 / 8:  # a hole inside the body
                i = rng.integers(len(xs))
                cv2.ellipse(m, (int(xs[i]), int(ys[i])), (int(rng.integers(4, 10)), int(rng.integers(4, 10))),
                            float(rng.uniform(0, 180)), 0, 360, 0, -1)
            if len(xs) and rng.random() < 1 / 8:  # a blob beside it
                i = rng.integers(len(xs))
                cx, cy = int(xs[i] + rng.integers(-25, 26)), int(ys[i] + rng.integers(-25, 26))
                cv2.ellipse(m, (cx, cy), (int(rng.integers(6, 16)), int(rng.integers(6, 16))),
                            float(rng.uniform(0, 180)), 0, 360, 255, -1)
            cv2.imwrite(str(path), m)
        axis = rng.normal(size=3)
        turn = axis_angle_to_matrix(axis / np.linalg.norm(axis) * np.radians(0.3))
        move = rng.normal(size=3)
        cams["R"][c] = turn @ np.asarray(cams["R"][c])
        cams["T"][c] = np.asarray(cams["T"][c]) + (move / np.linalg.norm(move) * 5.0).reshape(-1, 1)  # mm
    np.save(tmp / "annots.npy", annots, allow_pickle=True)
    params = sorted((tmp / "params").glob("*.npy"), key=lambda p: int(p.stem))
    T = len(params)
    joints = _smooth_noise(rng, (T, 23, 3), 5.0, np.radians(3.0) / np.sqrt(3))  # about 3 degrees a joint
    root_turn = _smooth_noise(rng, (T, 3), 5.0, np.radians(1.0) / np.sqrt(3))
    root_move = _smooth_noise(rng, (T, 3), 5.0, 0.015 / np.sqrt(3))
    for t, path in enumerate(params):
        p = np.load(path, allow_pickle=True).item()
        poses = p["poses"].reshape(24, 3).copy()
        poses[1:] += joints[t]
        p["poses"] = poses.reshape(1, 72)
        p["Rh"] = matrix_to_axis_angle(axis_angle_to_matrix(root_turn[t]) @ axis_angle_to_matrix(p["Rh"][0]))[None]
        p["Th"] = p["Th"] + root_move[t]
        np.save(path, p, allow_pickle=True)
    tmp.rename(out)
    return out


def pose_errors(truth, given, model) -> dict:
    """How far the given poses and the refined ones are from the truth over the training
    frames: the mean angle of each joint's rotation error (degrees, the root's apart) and the
    mean root translation error (cm)."""
    from bridge.rotations import axis_angle_to_matrix, matrix_to_axis_angle

    def angles(a, b):
        R = np.swapaxes(axis_angle_to_matrix(a), -1, -2) @ axis_angle_to_matrix(b)
        return np.degrees(np.linalg.norm(matrix_to_axis_angle(R), axis=-1))

    out = {}
    for name, poses, trans in (("given", given.poses, given.trans), ("refined", model.refined_poses, model.refined_trans)):
        e = angles(truth.poses, poses)
        out.update({f"{name}_joint_deg": round(float(e[:, 1:].mean()), 3), f"{name}_root_deg": round(float(e[:, 0].mean()), 3),
                    f"{name}_trans_cm": round(100 * float(np.linalg.norm(truth.trans - trans, axis=-1).mean()), 3)})
    return out


def synthetic_split(folder, body):
    """The easy protocol's datasets (train, held-out views, held-out frames, unseen motion or
    None without ../shared), for ablations.py and encodings.py."""
    from avatar.capture.data import load_zju

    subject, unseen = protocol_data(Path(folder), "easy", body)
    pelvis = body.arrays["rest_joints"][0]
    train_cams, test_cams = LAYOUTS["even"]
    return [load_zju(subject, pelvis=pelvis, cameras=train_cams, frames=list(range(30))),
            load_zju(subject, pelvis=pelvis, cameras=test_cams, frames=list(range(0, 30, 3))),
            load_zju(subject, pelvis=pelvis, cameras=test_cams, frames=list(range(30, 40))),
            load_zju(unseen[0], pelvis=pelvis, cameras=test_cams) if unseen else None]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", help="keep captures and fitted avatars here and reuse the captures (default: a "
                                   "temporary folder)")
    ap.add_argument("--protocol", nargs="+", default=["easy", "hard"], choices=["easy", "hard", "real"])
    ap.add_argument("--layout", nargs="+", default=["even", "half"], choices=list(LAYOUTS),
                    help="hard protocol's camera layouts (easy: even only)")
    ap.add_argument("--model", nargs="+", default=["lean"])
    ap.add_argument("--iters", type=int, default=1200)
    ap.add_argument("--gaussians", type=int, default=20_000)
    ap.add_argument("--train-cams", type=int, default=4, help="the first N of the layout's training cameras")
    ap.add_argument("--lr", type=float, default=1e-3,
                    help="fit's lr: the skinning logits' rate (lean), the networks' (3dgs-avatar); 0 freezes them")
    ap.add_argument("--model-option", action="append", default=[], metavar="KEY=VALUE",
                    help="passed to the model (ablations), e.g. shading=0")
    ap.add_argument("--loss-weight", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--fit-option", action="append", default=[], metavar="KEY=VALUE",
                    help="passed to fit() (JSON values), e.g. refine_poses=false or robust_masks=false")
    ap.add_argument("--real-variants", nargs="+", default=["real-clean", "real"], choices=["real-clean", "real"],
                    help="the real protocol's fits: on the exact capture, on its corrupted copy, or both")
    ap.add_argument("--tag", default="", help="a name for this variant in the output and the avatar files")
    ap.add_argument("--reuse", action="store_true",
                    help="evaluate the avatar files already in --data instead of fitting them again")
    args = ap.parse_args()
    from avatar.body import BodyModel
    from avatar.capture.data import load_zju
    from avatar.fit.evaluate import evaluate
    from avatar.fit.train import fit, load_avatar

    options = {k: json.loads(v) for k, v in (o.split("=", 1) for o in args.model_option)}
    weights = {k: float(v) for k, v in (o.split("=", 1) for o in args.loss_weight)}
    fit_options = {k: json.loads(v) for k, v in (o.split("=", 1) for o in args.fit_option)}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.data or tmp)
        folder.mkdir(exist_ok=True)
        results = {}
        for protocol in args.protocol:
            body, source = hard_body(folder) if protocol in ("hard", "real") else (BodyModel.default(), "default")
            t = time.perf_counter()
            subject, unseen = protocol_data(folder, protocol, body)
            print(json.dumps({"bench": "fit_data", "protocol": protocol, "synth_s": round(time.perf_counter() - t, 1)}),
                  flush=True)
            pelvis = body.arrays["rest_joints"][0]
            # the real protocol fits the exact capture and its corrupted copy, judged alike
            variants = [(v, subject if v == "real-clean" else real_capture(subject, folder / "real" / "subject_real"))
                        for v in args.real_variants] if protocol == "real" else [(protocol, subject)]
            for (variant, source_root), layout in ((v, lay) for v in variants
                                                   for lay in (args.layout if protocol == "hard" else ["even"])):
                train_cams, test_cams = LAYOUTS[layout]
                train = load_zju(source_root, pelvis=pelvis, cameras=train_cams[:args.train_cams],
                                 frames=list(range(30)))
                splits = {"held-out views": load_zju(subject, pelvis=pelvis, cameras=test_cams, frames=list(range(0, 30, 3))),
                          "held-out frames": load_zju(subject, pelvis=pelvis, cameras=test_cams, frames=list(range(30, 40)))}
                for u in unseen:
                    splits[f"unseen motion {u.name[7:]}"] = load_zju(u, pelvis=pelvis,
                                                                     cameras=None if protocol != "easy" else test_cams)
                for kind in args.model:
                    name = "_".join(x for x in (variant, layout, f"{args.train_cams}cam", kind, args.tag) if x)
                    timings = {}
                    t0 = time.perf_counter()
                    out = folder / f"{name}.pt"
                    common = {"protocol": variant, "layout": layout, "train_cams": args.train_cams, "model": kind,
                              "tag": args.tag}
                    if args.reuse and out.exists():
                        model = load_avatar(out, body)
                        print(json.dumps({"bench": "fit", **common, "reused": str(out)}), flush=True)
                    if out.exists() and not args.reuse:
                        out.unlink()
                    if not out.exists():
                        model = fit(train, body, out, iterations=args.iters, num_gaussians=args.gaussians,
                                    progress=False, timings=timings, model=kind, body_source=source,
                                    model_options=options, loss_weights=weights or None, lr=args.lr,
                                    **fit_options)
                        wall = time.perf_counter() - t0
                        print(json.dumps({"bench": "fit", **common, "iterations": args.iters, "lr": args.lr,
                                          "options": options, "loss_weights": weights, "fit_options": fit_options,
                                          "gaussians_end": model.num_gaussians, "wall_s": round(wall, 1),
                                          "it_per_s": round(args.iters / wall, 2),
                                          "phase_s": {k: round(v, 1) for k, v in timings.items()}}), flush=True)
                    saved = load_avatar(out, body) if variant == "real" else None  # the file holds the refined poses
                    if saved is not None and saved.refined_poses is not None:
                        truth = load_zju(subject, pelvis=pelvis, cameras=train_cams[:args.train_cams], frames=list(range(30)))
                        print(json.dumps({"bench": "pose_refinement", **common, **pose_errors(truth, train, saved)}),
                              flush=True)
                    unseen_all = []
                    for split, ds in splits.items():
                        r = evaluate(model, ds, frame_latent=None)
                        results[(variant, layout, kind, split)] = r
                        if split.startswith("unseen"):
                            unseen_all.append(r)
                        print(json.dumps({"bench": "fit_eval", **common, "split": split, **r}), flush=True)
                    if unseen_all:
                        mean = {k: round(float(np.mean([r[k] for r in unseen_all])), 3)
                                for k in ("psnr_masked", "ssim_masked")}
                        results[(variant, layout, kind, "unseen motion")] = mean
                        print(json.dumps({"bench": "fit_eval", **common, "split": "unseen motion (mean)", **mean}),
                              flush=True)
        for kind in args.model:
            for split in ("held-out views", "held-out frames", "unseen motion"):
                easy, hard = results.get(("easy", "even", kind, split)), results.get(("hard", "even", kind, split))
                if easy and hard:
                    print(json.dumps({"bench": "gap", "model": kind, "split": split, "easy_minus_hard_psnr_masked":
                                      round(easy["psnr_masked"] - hard["psnr_masked"], 2)}), flush=True)
                clean, real = results.get(("real-clean", "even", kind, split)), results.get(("real", "even", kind, split))
                if clean and real:
                    print(json.dumps({"bench": "real_gap", "model": kind, "split": split,
                                      "clean_minus_real_psnr_masked": round(clean["psnr_masked"] - real["psnr_masked"], 2)}),
                          flush=True)


if __name__ == "__main__":
    main()
