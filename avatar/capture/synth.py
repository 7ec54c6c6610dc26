"""Synthetic multi-view data in ZJU-MoCap's raw layout, for fitting tests and benchmarks.

A subject (the default body, optionally "clothed": pushed out along its normals by a smooth
offset so its surface is not the template's) is posed by a motion and rendered from cameras on
a circle by a triangle-mesh ray caster (warp's BVH mesh queries, independent of splat_cpu),
with a procedural texture fixed to the body (stripes, checks, a small block print: hard edges
a few pixels wide) and Lambert shading, 3×3 rays a pixel. Framed like ZJU-MoCap: the subject
stays on its spot at the ring's centre (the motion's horizontal travel is removed) and takes
about 70 % of the frame's height. Masks mark the pixels the subject covers at least half of.
Files written, as ZJU-MoCap's raw release lays them out:

    annots.npy                        {"cams": {"K", "D", "R", "T" (mm)}, "ims": [{"ims": [...]}]}
    Camera_B{c}/{t:06d}.jpg           images (quality 95)
    mask_cihp/Camera_B{c}/{t:06d}.png masks (255 = subject)
    params/{t}.npy                    {"Rh", "Th", "poses", "shapes"} (EasyMocap convention)
    vertices/{t}.npy                  world-space vertices (the clothed surface that was rendered)

EasyMocap's convention: world vertices = R(Rh)·v + Th, with v the body posed by `poses` whose
root rotation is zero and without translation; cameras map world x to R x + T/1000.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
import warp as wp

from bridge.outputs import atomic_folder, check_folder_target
from bridge.motion import Motion, MotionFormatError
from bridge.rotations import axis_angle_to_matrix

from splat_cpu import init_warp  # importing splat_cpu also quiets warp's start-up banner

from avatar.body.model import BodyModel
from avatar.body.surface import vertex_normals

wp.set_module_options({"enable_backward": False})
DEVICE = "cpu"


@wp.func
def cell_hash(i: int, j: int):
    """A pseudo-random value in [0, 1) per integer cell."""
    h = (i * 73856093) ^ (j * 19349663)
    h = (h ^ (h >> 13)) * 1274126177
    return float((h >> 8) & 65535) / 65536.0


@wp.func
def texture(p: wp.vec3, segment: int):
    """A pattern in the body's rest-pose coordinates, by segment: 2.5 cm horizontal stripes on
    the shirt with a 1.5 cm block print on the chest, 4 cm checks with pinstripes on the
    trousers, fine low-contrast stripes in the hair, gentle variation on skin and shoes. Hard
    edges everywhere but on the skin: detail at the scale of a few pixels."""
    if segment == 2:  # upper clothing
        if p[2] > 0.04 and wp.abs(p[0]) < 0.11 and p[1] > 0.0 and p[1] < 0.2:  # chest print
            v = cell_hash(int(wp.floor(p[0] / 0.015)), int(wp.floor(p[1] / 0.015)))
            return wp.where(v > 0.5, 0.15, 1.0)
        return wp.where(wp.sin(p[1] * 6.2831853 / 0.025) > 0.0, 1.0, 0.3)
    if segment == 3:  # lower clothing
        c = wp.sin(p[0] * 78.5) * wp.sin(p[1] * 78.5) * wp.sin(p[2] * 78.5)
        pin = wp.where(wp.abs(wp.sin(p[0] * 6.2831853 / 0.012)) > 0.92, 0.6, 1.0)
        return wp.where(c > 0.0, 1.0, 0.4) * pin
    if segment == 1:  # hair
        return 0.8 + 0.2 * wp.where(wp.sin((p[0] + p[2]) * 900.0) > 0.0, 1.0, 0.0)
    return 0.9 + 0.1 * wp.sin(p[0] * 40.0) * wp.sin(p[1] * 40.0)


SUPERSAMPLE = 3  # rays per pixel along each axis: the images are anti-aliased, as a camera's are


@wp.kernel
def ray_cast(
    posed: wp.uint64,
    rest: wp.uint64,
    colors: wp.array(dtype=wp.vec3),  # per face
    segments: wp.array(dtype=int),  # per face
    cam_R: wp.mat33,  # world-to-camera rotation
    cam_c: wp.vec3,  # camera centre, world
    fx: float, fy: float, cx: float, cy: float,
    light: wp.vec3,
    ambient: float,
    specular: float,
    shininess: float,
    image: wp.array2d(dtype=wp.vec3),
    mask: wp.array2d(dtype=wp.uint8),
):
    y, x = wp.tid()
    background = wp.vec3(0.5, 0.5, 0.5)
    total = wp.vec3(0.0, 0.0, 0.0)
    hits = int(0)
    for sy in range(SUPERSAMPLE):
        for sx in range(SUPERSAMPLE):
            u = float(x) + (float(sx) + 0.5) / float(SUPERSAMPLE)
            v = float(y) + (float(sy) + 0.5) / float(SUPERSAMPLE)
            d = wp.normalize(wp.transpose(cam_R) * wp.vec3((u - cx) / fx, (v - cy) / fy, 1.0))
            q = wp.mesh_query_ray(posed, cam_c, d, 100.0)
            if q.result:
                p_rest = wp.mesh_eval_position(rest, q.face, q.u, q.v)
                n = q.normal
                if wp.dot(n, d) > 0.0:
                    n = -n
                lit = wp.dot(n, light)
                shade = ambient + (1.0 - ambient) * wp.max(lit, 0.0)
                total += colors[q.face] * (texture(p_rest, segments[q.face]) * shade)
                if lit > 0.0 and specular > 0.0:  # Blinn-Phong: a white highlight where the half vector meets n
                    h = wp.normalize(light - d)
                    total += wp.vec3(1.0, 1.0, 1.0) * (specular * wp.pow(wp.max(wp.dot(n, h), 0.0), shininess))
                hits += 1
            else:
                total += background
    image[y, x] = total / float(SUPERSAMPLE * SUPERSAMPLE)
    # the mask marks pixels the subject covers at least half of, as a segmentation would
    mask[y, x] = wp.where(2 * hits >= SUPERSAMPLE * SUPERSAMPLE, wp.uint8(255), wp.uint8(0))


SEGMENT_COLORS = np.array([[0.95, 0.75, 0.62], [0.30, 0.20, 0.14], [0.85, 0.25, 0.20],
                           [0.20, 0.35, 0.65], [0.25, 0.22, 0.20]])


def clothing_offset(body: BodyModel, amount: float = 0.015) -> np.ndarray:
    """Per-vertex offsets along the normals: up to `amount` metres on the clothed segments,
    varying smoothly (a few cm scale) so the surface is no longer the template's."""
    v = body.v_template.double().numpy()
    n = vertex_normals(v, body.arrays["faces"])
    clothed = np.isin(body.arrays["segments"], [2, 3]) if body.arrays["segments"] is not None else np.ones(len(v), bool)
    wave = 0.6 + 0.4 * np.sin(v[:, 1] * 25.0) * np.cos(v[:, 0] * 18.0)
    return n * (amount * wave * clothed)[:, None]


def ring_cameras(n: int, size: int, radius: float = 3.0, height: float = 0.3, target_y: float = 0.0,
                 subject_height: float = 1.7, fill: float = 0.72, azimuth: float = 0.0):
    """n cameras on a circle around the origin, the first at `azimuth` degrees from +Z (the
    body's front), `height` metres above (0, target_y, 0) and looking at it, with the focal
    length at which a standing subject of `subject_height` metres at the centre takes `fill`
    of the frame's height (ZJU-MoCap's framing): K (n,3,3), R (n,3,3) world-to-camera,
    centres (n,3)."""
    f = fill * size * radius / subject_height
    from avatar.capture.data import look_at

    Ks, Rs, cs = [], [], []
    for i in range(n):
        a = 2 * math.pi * i / n + math.radians(azimuth)
        c = np.array([radius * math.sin(a), target_y + height, radius * math.cos(a)])
        V = look_at(c, [0.0, target_y, 0.0])
        Ks.append([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1]])
        Rs.append(V[:3, :3])
        cs.append(c)
    return np.array(Ks, float), np.array(Rs), np.array(cs)


LIGHT = (0.4, 0.8, 0.45)  # world direction towards the light: above, in front, to the subject's left


def write_synthetic(out, motion: Motion, *, cameras: int = 8, size: int = 512, frames: int | None = None,
                    clothing: bool = True, progress: bool = True, body: BodyModel | None = None,
                    light=LIGHT, ambient: float = 0.35, azimuth: float = 0.0, camera_height: float = 0.3,
                    quality: int = 95, specular: float = 0.0, shininess: float = 40.0) -> Path:
    """Render `motion` (its first `frames` frames) on `body` (default: the default body; it needs
    segments, for the texture) into `out` in the ZJU raw layout (see the module docstring).
    Lambert shading under a light fixed in the world (`light`, a direction; `ambient` the share
    of unlit brightness), with white Blinn-Phong highlights of strength `specular` (0: none)
    and exponent `shininess`; the ring's first camera at `azimuth` degrees, `camera_height` above
    the subject's middle; JPEG `quality`. Written to a temporary folder, renamed at the end."""
    import cv2
    from tqdm import tqdm

    init_warp()
    out = Path(out)
    check_folder_target(out)  # new or empty: fail before the rendering, not after
    if cameras < 1 or size < 16:
        raise MotionFormatError(f"--cameras must be >= 1 and --size >= 16, got {cameras} and {size}")
    body = BodyModel.default() if body is None else body
    if body.arrays["segments"] is None:
        raise MotionFormatError(f"{body.name}: synth needs a body with segments (the default body, or one "
                                "saved by BodyModel.save)")
    T = motion.num_frames if frames is None else min(frames, motion.num_frames)
    if T < 1:
        raise MotionFormatError("the motion has no frames")
    poses = torch.as_tensor(motion.poses[:T], dtype=torch.float32)
    trans = np.asarray(motion.trans[:T], dtype=np.float64).copy()
    trans[:, [0, 2]] = 0.0  # the subject stays on its spot at the ring's centre, as ZJU-MoCap's do
    offset = torch.from_numpy(clothing_offset(body) if clothing else np.zeros((body.num_vertices, 3))).float()
    # skin the clothed surface with the body's transforms
    rest = body.v_template + offset
    lo, hi = float(body.v_template[:, 1].min()), float(body.v_template[:, 1].max())
    K, R, centres = ring_cameras(cameras, size, target_y=(lo + hi) / 2 + float(trans[:, 1].mean()),
                                 subject_height=hi - lo, azimuth=azimuth, height=camera_height)
    T_mm = np.einsum("nij,nj->ni", -R, centres) * 1000.0
    faces = body.arrays["faces"]
    face_seg = body.arrays["segments"][faces[:, 0]]
    face_colors = wp.array(SEGMENT_COLORS[face_seg], dtype=wp.vec3, device=DEVICE)
    face_segments = wp.array(face_seg.astype(np.int32), dtype=int, device=DEVICE)
    rest_mesh = wp.Mesh(points=wp.array(rest.numpy(), dtype=wp.vec3, device=DEVICE),
                        indices=wp.array(faces.astype(np.int32).ravel(), dtype=int, device=DEVICE))
    posed_pts = wp.array(rest.numpy(), dtype=wp.vec3, device=DEVICE)
    posed_mesh = wp.Mesh(points=posed_pts, indices=wp.array(faces.astype(np.int32).ravel(), dtype=int, device=DEVICE))
    light = wp.vec3(*(np.asarray(light, float) / np.linalg.norm(light)))
    with atomic_folder(out) as tmp:
        for c in range(cameras):
            (tmp / f"Camera_B{c + 1}").mkdir()
            (tmp / "mask_cihp" / f"Camera_B{c + 1}").mkdir(parents=True)
        (tmp / "params").mkdir()
        (tmp / "vertices").mkdir()
        image = wp.zeros((size, size), dtype=wp.vec3, device=DEVICE)
        mask = wp.zeros((size, size), dtype=wp.uint8, device=DEVICE)
        root_R = axis_angle_to_matrix(poses[:, 0]).double().numpy()
        J0 = body.rest_joints[0].double().numpy()
        local = poses.clone()
        local[:, 0] = 0.0
        ims = []
        for t in tqdm(range(T), desc="synth", unit="frame", disable=not progress):
            A = body.forward(poses[t:t + 1]).transforms[0]
            M = torch.einsum("vj,jrc->vrc", body.weights, A[:, :3, :])
            world = ((M[..., :3] @ rest[..., None])[..., 0] + M[..., 3]).double().numpy() + trans[t]
            posed_pts.assign(world.astype(np.float32))
            posed_mesh.refit()
            names = []
            for c in range(cameras):
                wp.launch(ray_cast, (size, size), device=DEVICE, inputs=[
                    posed_mesh.id, rest_mesh.id, face_colors, face_segments, wp.mat33(*R[c].ravel()),
                    wp.vec3(*centres[c]), float(K[c, 0, 0]), float(K[c, 1, 1]), float(K[c, 0, 2]),
                    float(K[c, 1, 2]), light, float(ambient), float(specular), float(shininess)], outputs=[image, mask])
                rgb = (np.clip(image.numpy(), 0, 1) * 255 + 0.5).astype(np.uint8)
                name = f"Camera_B{c + 1}/{t:06d}.jpg"
                cv2.imwrite(str(tmp / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
                cv2.imwrite(str(tmp / "mask_cihp" / f"Camera_B{c + 1}/{t:06d}.png"), mask.numpy())
                names.append(name)
            ims.append({"ims": names})
            # EasyMocap: world = R(Rh) v + Th, v posed without root rotation or translation
            Th = trans[t] + J0 - root_R[t] @ J0
            np.save(tmp / "params" / f"{t}.npy", {
                "Rh": poses[t, 0].double().numpy()[None], "Th": Th[None],
                "poses": local[t].reshape(1, 72).double().numpy(), "shapes": np.zeros((1, 10))})
            np.save(tmp / "vertices" / f"{t}.npy", world.astype(np.float32))
        np.save(tmp / "annots.npy", {"cams": {"K": list(K), "D": [np.zeros((5, 1)) for _ in range(cameras)],
                                              "R": list(R), "T": list(T_mm[..., None])}, "ims": ims})
    return out
