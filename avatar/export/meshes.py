"""Exports that need a body: ARAH / 3DGS-Avatar per-frame SMPL files, and posed meshes."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from bridge.outputs import MARKER, atomic_output, check_file_target, check_folder_target
from bridge.errors import OutputError, UsageError
from bridge.motion import Motion

from avatar.body.model import BodyModel
from avatar.body.motion import pose_motion

__all__ = ["save_arah_sequence", "save_meshes", "MESH_FORMATS"]

MESH_FORMATS = (".obj", ".ply", ".glb")


def _savez(path, arrays) -> None:
    with open(path, "wb") as f:  # a file object: np.savez would append ".npz" to a name
        np.savez(f, **arrays)


def save_arah_sequence(motion: Motion, body: BodyModel, folder, betas=None) -> list[Path]:
    """Write `folder/models/%06d.npz`, the per-frame SMPL files that ARAH and 3DGS-Avatar read
    for novel-pose animation, one per frame of the motion.

    Each holds root_orient (3), pose_body (63), pose_hand (6) (SMPL's axis-angle split as
    those projects split it), trans (3), betas, minimal_shape (V, 3: the shaped body in the
    zero pose), Jtr_posed (24, 3: posed joints, trans included) and bone_transforms
    (24, 4, 4: the skinning transforms, trans not included), all float32. Existing files of
    the same names are replaced, each only once complete.
    """
    folder = Path(folder)
    models = folder / "models"
    try:
        models.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"{folder}: cannot create the output folder ({e})") from None
    nb = body.num_betas
    b = np.zeros(max(nb, 10), np.float32) if betas is None else np.asarray(betas, np.float32).ravel()
    minimal_shape = body.rest_shape(None if betas is None else b[None])[0][0]
    poses = np.asarray(motion.poses, dtype=np.float32)
    written = []
    for idx, out, trans in pose_motion(motion, body, betas=None if betas is None else b[None]):
        for k, t in enumerate(idx):
            path = models / f"{t:06d}.npz"
            arrays = dict(
                root_orient=poses[t, 0], pose_body=poses[t, 1:22].reshape(63),
                pose_hand=poses[t, 22:24].reshape(6), trans=trans[k].astype(np.float32),
                betas=b, minimal_shape=minimal_shape,
                Jtr_posed=(out.joints[k].numpy() + trans[k]).astype(np.float32),
                bone_transforms=out.transforms[k].numpy().astype(np.float32),
            )
            with atomic_output(path) as tmp:
                _savez(tmp, arrays)
            written.append(path)
    return written


def save_meshes(motion: Motion, body: BodyModel, out, frame: int | None = None) -> list[Path]:
    """Posed meshes with trimesh. `out` with a mesh extension (.obj, .ply, .glb) gets one
    frame (`frame`, default 0); any other path is a folder that gets every frame as
    `%06d.ply` (or one frame when `frame` is given)."""
    import trimesh

    out = Path(out)
    single = out.suffix.lower() in MESH_FORMATS
    if out.suffix and not single:
        raise UsageError(f"{out}: unknown mesh extension '{out.suffix}'; use "
                         f"{', '.join(MESH_FORMATS)}, or a folder for all frames")
    T = motion.num_frames
    if frame is not None and not 0 <= frame < T:
        raise UsageError(f"--frame {frame}: the motion has frames 0..{T - 1}")
    frames = [frame if frame is not None else 0] if single or frame is not None else list(range(T))
    if single:
        check_file_target(out)
        targets = {frames[0]: out}
    else:
        check_folder_target(out, lambda name: re.match(r"^\d{6}\.ply$", name) is not None)
        try:
            out.mkdir(exist_ok=True)
            (out / MARKER).write_text("meshes written by motion2avatar mesh\n")
        except OSError as e:
            raise OutputError(f"{out}: cannot create the output folder ({e})") from None
        targets = {t: out / f"{t:06d}.ply" for t in frames}
    faces = body.arrays["faces"]
    written = []
    for idx, posed, trans in pose_motion(motion, body, frames):
        for k, t in enumerate(idx):
            mesh = trimesh.Trimesh(posed.vertices[k].numpy() + trans[k], faces, process=False)
            path = targets[int(t)]
            with atomic_output(path) as tmp:
                mesh.export(tmp, file_type=path.suffix[1:].lower())
            written.append(path)
    return written
