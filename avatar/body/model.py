"""Body models with SMPL's skeleton: SMPL files a user supplies, or the embedded default body.

`BodyModel.forward` follows SMPL's definition (Loper et al. 2015; smplx's `lbs`), in torch,
batched and differentiable:

1. shape: v_shaped = v_template + shapedirs · betas
2. joints: J = J_regressor · v_shaped (the fixed rest joints when the model has no regressor)
3. pose blend shapes: v_posed = v_shaped + posedirs · vec(R(θ_j) − I) over joints 1..23
4. kinematic chain (`bridge.skeleton.forward_kinematics`): global joint rotations G_j and
   positions; the skinning transforms A_j = [G_j | p_j − G_j J_j] map rest to posed space
5. linear blend skinning: v = Σ_j w_j A_j v_posed, then + trans

The default body (`BodyModel.default()`) has no shape or pose blend shapes: steps 1 and 3 are
the identity for it, and betas are rejected.
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from bridge.errors import UserError
from bridge.rotations import axis_angle_to_matrix, is_tensor
from bridge.safe_pickle import SafeUnpickler, UnsafePickleError, load_npz
from bridge.skeleton import NUM_JOINTS, PARENTS, forward_kinematics

if TYPE_CHECKING:
    import torch

__all__ = ["BodyModel", "BodyOutput", "BodyModelError"]

ASSET = Path(__file__).resolve().parent / "assets" / "default_body.npz"
SEGMENT_NAMES = ("skin", "hair", "upper_clothing", "lower_clothing", "shoes")
# sRGB-ish colours of the segments: a neutral mannequin in a blue shirt and dark trousers (the
# default avatar's, and the vertex colours of exported meshes)
SEGMENT_COLOURS = {
    "skin": (0.87, 0.72, 0.62),
    "hair": (0.22, 0.15, 0.11),
    "upper_clothing": (0.25, 0.45, 0.78),
    "lower_clothing": (0.22, 0.23, 0.28),
    "shoes": (0.12, 0.12, 0.13),
}


class BodyModelError(UserError):
    """A body model file or argument is not what a body model needs."""


@dataclass
class BodyOutput:
    """Posed bodies: vertices (B, V, 3), joints (B, 24, 3), and the skinning transforms
    (B, 24, 4, 4) that map rest-pose points to posed ones (before `trans` is added)."""

    vertices: torch.Tensor
    joints: torch.Tensor
    transforms: torch.Tensor


def _numpy(x):
    return x.detach().cpu().numpy() if is_tensor(x) else x


def _as_array(key: str, x):
    """A body field as the body holds it: a copy, int64 for indices, float32 otherwise."""
    return None if x is None else np.array(_numpy(x), dtype=np.int64 if key in ("faces", "segments") else np.float32)


_FIELDS = ("v_template", "faces", "weights", "rest_joints", "shapedirs", "posedirs", "J_regressor", "segments")


def _field(key: str):
    """A torch view of one of the body's arrays, made on first use: loading a body (and
    exporting it) needs no torch."""

    def get(self):
        if key not in self._tensors:
            import torch

            a = self.arrays[key]
            self._tensors[key] = None if a is None else torch.from_numpy(a)
        return self._tensors[key]

    def set(self, value):  # as plain attributes could be set before (no checks then either)
        self.arrays[key] = _as_array(key, value)
        self._tensors.pop(key, None)

    return property(get, set)


class BodyModel:
    """Template, skinning weights and SMPL's 24-joint skeleton, posed by SMPL axis-angle poses.

    Attributes (torch, float32): v_template (V, 3), faces (F, 3) int64, weights (V, 24),
    rest_joints (24, 3), parents (24,) int64 (SMPL's), and when the model has them shapedirs
    (V, 3, S), posedirs (207, V·3) as smplx stores it, J_regressor (24, V). `segments` (V,)
    int64 indexes SEGMENT_NAMES for the default body, else None. `arrays` holds the same as
    numpy arrays (the tensors share their memory), for code that runs without torch.
    """

    def __init__(self, v_template, faces, weights, rest_joints=None, shapedirs=None,
                 posedirs=None, J_regressor=None, segments=None, name="body"):
        self.name = name
        given = dict(v_template=v_template, faces=faces, weights=weights, shapedirs=shapedirs, posedirs=posedirs,
                     J_regressor=J_regressor, segments=segments)
        a = {k: _as_array(k, x) for k, x in given.items()}
        V = a["v_template"].shape[0] if a["v_template"].ndim == 2 else -1
        checks = [
            ("v_template", (V, 3)),
            ("faces", (a["faces"].shape[0] if a["faces"].ndim else -1, 3)),
            ("weights", (V, NUM_JOINTS)),
        ]
        if a["shapedirs"] is not None:
            checks.append(("shapedirs", (V, 3, a["shapedirs"].shape[-1])))
        if a["posedirs"] is not None:
            checks.append(("posedirs", ((NUM_JOINTS - 1) * 9, V * 3)))
        if a["J_regressor"] is not None:
            checks.append(("J_regressor", (NUM_JOINTS, V)))
        if a["segments"] is not None:
            checks.append(("segments", (V,)))
        for key, shape in checks:
            value = a[key]
            if V < 0 or tuple(value.shape) != shape:
                raise BodyModelError(f"{name}: '{key}' must have shape {shape}, got {tuple(value.shape)}")
            if value.dtype.kind == "f" and not np.isfinite(value).all():
                raise BodyModelError(f"{name}: '{key}' has non-finite values")
        if a["faces"].size and (a["faces"].min() < 0 or a["faces"].max() >= V):
            raise BodyModelError(f"{name}: 'faces' index vertices outside [0, {V})")
        if rest_joints is None:
            if a["J_regressor"] is None:
                raise BodyModelError(f"{name}: needs either 'rest_joints' or 'J_regressor'")
            rest_joints = a["J_regressor"] @ a["v_template"]
        a["rest_joints"] = _as_array("rest_joints", rest_joints)
        if tuple(a["rest_joints"].shape) != (NUM_JOINTS, 3):
            raise BodyModelError(f"{name}: 'rest_joints' must have shape (24, 3), got {tuple(a['rest_joints'].shape)}")
        self.arrays = a
        self._tensors = {}

    v_template, faces, weights, rest_joints = (_field(k) for k in _FIELDS[:4])
    shapedirs, posedirs, J_regressor, segments = (_field(k) for k in _FIELDS[4:])

    @property
    def parents(self):
        import torch

        return torch.tensor(PARENTS, dtype=torch.int64)

    @property
    def num_vertices(self) -> int:
        return self.arrays["v_template"].shape[0]

    @property
    def num_betas(self) -> int:
        return 0 if self.arrays["shapedirs"] is None else self.arrays["shapedirs"].shape[-1]

    # ------------------------------------------------------------------ posing

    def rest_shape(self, betas=None):
        """Steps 1-2 in numpy: (v_shaped (B, V, 3), joints (B, 24, 3)) float32 for betas (B, S)
        or (S,) (B = 1 for None), S ≤ num_betas."""
        a = self.arrays
        if betas is None:
            return a["v_template"][None], a["rest_joints"][None]
        betas = self._check_betas(np.asarray(_numpy(betas), dtype=np.float32))
        return self._blend(betas, a, np.einsum, lambda x, n: np.broadcast_to(x, (n, *x.shape)).copy())

    def shape(self, betas=None):
        """Steps 1-2 in torch, differentiable in `betas`: (v_shaped (B, V, 3) or (1, V, 3),
        joints (B, 24, 3) or (1, 24, 3)); see `rest_shape`."""
        import torch

        if betas is None:
            return self.v_template[None], self.rest_joints[None]
        betas = self._check_betas(torch.as_tensor(betas, dtype=torch.float32))
        fields = {k: getattr(self, k) for k in ("v_template", "shapedirs", "J_regressor", "rest_joints")}
        return self._blend(betas, fields, torch.einsum, lambda x, n: x.expand(n, *x.shape))

    def _check_betas(self, betas):
        if betas.ndim == 1:
            betas = betas[None]
        finite = np.isfinite(_numpy(betas)).all() if betas.ndim == 2 else False
        if betas.ndim != 2 or not finite:
            raise BodyModelError(f"{self.name}: betas must be finite, shape (B, S); got {tuple(betas.shape)}")
        if betas.shape[1] > self.num_betas:
            if self.num_betas == 0:
                raise BodyModelError(f"{self.name}: this body has no shape space; pass betas=None")
            raise BodyModelError(
                f"{self.name}: {betas.shape[1]} betas given, the model holds {self.num_betas}")
        return betas

    @staticmethod
    def _blend(betas, f, einsum, expand):
        """Shape blend and joint regression, written once for numpy and torch."""
        v = f["v_template"] + einsum("bs,vcs->bvc", betas, f["shapedirs"][..., :betas.shape[1]])
        J = einsum("jv,bvc->bjc", f["J_regressor"], v) if f["J_regressor"] is not None else (
            expand(f["rest_joints"], v.shape[0]))
        return v, J

    def forward(self, poses, trans=None, betas=None) -> BodyOutput:
        """Pose the body.

        Args:
            poses: (B, 24, 3) or (B, 72) SMPL axis-angle (joint 0 is the global orientation).
            trans: optional (B, 3) SMPL ``transl``.
            betas: optional (B, S) or (S,) shape coefficients, S ≤ num_betas.
        Returns:
            BodyOutput with vertices (B, V, 3), joints (B, 24, 3), transforms (B, 24, 4, 4).
        """
        import torch

        poses = torch.as_tensor(poses, dtype=torch.float32)
        if poses.dim() == 2 and poses.shape[1] == NUM_JOINTS * 3:
            poses = poses.reshape(-1, NUM_JOINTS, 3)
        if poses.dim() != 3 or poses.shape[1:] != (NUM_JOINTS, 3):
            raise BodyModelError(f"{self.name}: poses must have shape (B, 24, 3) or (B, 72), got {tuple(poses.shape)}")
        if not torch.isfinite(poses).all():
            raise BodyModelError(f"{self.name}: poses has non-finite values")
        B = poses.shape[0]
        if trans is not None:
            trans = torch.as_tensor(trans, dtype=torch.float32)
            if trans.shape != (B, 3) or not torch.isfinite(trans).all():
                raise BodyModelError(f"{self.name}: trans must be finite, shape ({B}, 3); got {tuple(trans.shape)}")
        # 1-2.
        v_shaped, J = self.shape(betas)
        if v_shaped.shape[0] not in (1, B):
            raise BodyModelError(f"{self.name}: {v_shaped.shape[0]} betas rows for {B} poses")
        # 3.
        R = axis_angle_to_matrix(poses)
        v_posed = v_shaped
        if self.posedirs is not None:
            feature = (R[:, 1:] - torch.eye(3)).reshape(B, -1)
            v_posed = v_shaped + (feature @ self.posedirs).reshape(B, -1, 3)
        # 4.
        A, joints = _skinning_transforms(R, J)
        # 5.
        T = torch.einsum("vj,bjrc->bvrc", self.weights, A[..., :3, :])
        verts = (T[..., :3] @ v_posed.expand(B, -1, -1)[..., None])[..., 0] + T[..., 3]
        if trans is not None:
            verts = verts + trans[:, None]
            joints = joints + trans[:, None]
        return BodyOutput(verts, joints, A)

    __call__ = forward

    def transforms(self, poses, betas=None):
        """Steps 2-4 alone: the skinning transforms (B, 24, 4, 4) for poses (B, 24, 3), without
        posing the vertices (all a renderer of skinned Gaussians needs). A torch tensor in
        gives a tensor out (differentiable in betas); anything else is computed in numpy and
        gives a float32 array, so that rendering need not import torch."""
        tensor = is_tensor(poses) or is_tensor(betas)
        if tensor:
            import torch

            poses = torch.as_tensor(poses, dtype=torch.float32)
        else:
            poses = np.asarray(poses, dtype=np.float32)
        if poses.ndim != 3 or tuple(poses.shape[1:]) != (NUM_JOINTS, 3):
            raise BodyModelError(f"{self.name}: poses must have shape (B, 24, 3), got {tuple(poses.shape)}")
        if tensor:
            J = self.rest_joints[None] if betas is None else self.shape(betas)[1]
        else:
            J = self.rest_shape(betas)[1]
        return _skinning_transforms(axis_angle_to_matrix(poses), J)[0]

    # ------------------------------------------------------------------ loading

    @classmethod
    def default(cls) -> "BodyModel":
        """The embedded default body (derived from Anny's CC0 MakeHuman assets; see
        avatar/body/assets/README.md): neutral, in SMPL's T-pose and axes, metres."""
        if not ASSET.exists():
            raise BodyModelError(f"{ASSET}: the default body asset is missing from the installation")
        return cls._from_own_npz(load_npz(ASSET), ASSET, "default body")

    @classmethod
    def _from_own_npz(cls, data, path, name):
        """This project's body layout (`save`, avatar/body/assets/README.md): v_template, faces,
        weights, rest_joints and optionally segments, with no shape space."""
        return cls(data["v_template"], np.asarray(data["faces"]).astype(np.int64),
                   np.asarray(data["weights"], dtype=np.float32), rest_joints=data["rest_joints"],
                   segments=data.get("segments"), name=name)

    def save(self, path) -> None:
        """Write this body in the project's own layout (what the default body's asset holds), atomically;
        `from_smpl` and every `--body` read it back. Bodies with a shape space are not saved."""
        from bridge.outputs import atomic_output

        if self.arrays["shapedirs"] is not None or self.arrays["posedirs"] is not None:
            raise BodyModelError(f"{self.name}: a body with shape or pose blend shapes cannot be saved in "
                                 "this layout")
        a = self.arrays
        arrays = dict(v_template=a["v_template"], faces=a["faces"].astype(np.int32), weights=a["weights"],
                      rest_joints=a["rest_joints"])
        if a["segments"] is not None:
            arrays.update(segments=a["segments"].astype(np.uint8), segment_names=np.array(SEGMENT_NAMES))
        with atomic_output(Path(path)) as tmp, open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)

    @classmethod
    def from_smpl(cls, path, gender=None) -> "BodyModel":
        """Load SMPL as distributed: the chumpy-pickled `.pkl` (read without chumpy, through a
        restricted unpickler) or an smplx-style `.npz`; or a body in this project's own layout
        (`save`). `gender` only names the model (the file decides); the shape space is whatever
        the file holds."""
        path = Path(path)
        if not path.exists():
            raise BodyModelError(f"{path}: no such file")
        name = f"SMPL {gender}" if gender else f"SMPL ({path.name})"
        if path.suffix == ".npz":
            data = load_npz(path)
            if isinstance(data, dict) and "rest_joints" in data and "faces" in data:
                return cls._from_own_npz(data, path, f"body ({path.name})")
        else:
            data = _load_smpl_pickle(path)
        return cls._from_smpl_dict(data, path, name)

    @classmethod
    def _from_smpl_dict(cls, data, path, name):
        if not isinstance(data, dict):
            raise BodyModelError(f"{path}: expected a dict of SMPL arrays, got {type(data).__name__}")
        missing = [k for k in ("v_template", "f", "weights", "J_regressor", "kintree_table") if k not in data]
        if missing:
            raise BodyModelError(f"{path}: missing key(s) {', '.join(missing)} (found {', '.join(sorted(data))})")
        kintree = np.asarray(data["kintree_table"]).astype(np.int64)
        if kintree.shape != (2, NUM_JOINTS) or tuple(kintree[0, 1:]) != PARENTS[1:]:
            raise BodyModelError(
                f"{path}: 'kintree_table' is not SMPL's 24-joint tree (shape {kintree.shape}); "
                "SMPL+H/SMPL-X files are not supported")
        v = np.asarray(data["v_template"], dtype=np.float64)
        posedirs = data.get("posedirs")
        if posedirs is not None:  # SMPL stores (V, 3, 207); smplx's layout is (207, V·3)
            posedirs = np.asarray(posedirs, dtype=np.float64)
            if posedirs.ndim == 3:
                posedirs = posedirs.reshape(-1, posedirs.shape[-1]).T
        shapedirs = data.get("shapedirs")
        return cls(v, np.asarray(data["f"]).astype(np.int64), np.asarray(data["weights"]),
                   shapedirs=None if shapedirs is None else np.asarray(shapedirs),
                   posedirs=posedirs, J_regressor=np.asarray(data["J_regressor"]), name=name)


# ---------------------------------------------------------------------------------------------
# SMPL's pickles without chumpy


class _ChumpyArray:
    """Stands in for any chumpy object: its pickled state holds the value as 'x'."""

    def __setstate__(self, state):
        self.state = state


class _SparseMatrix:
    """Stands in for scipy.sparse csc/csr matrices (SMPL's J_regressor)."""

    def __setstate__(self, state):
        self.state = state


def _reconstructor(cls, base, state):
    # Python 2's protocol-0/1 pickles build objects with copy_reg._reconstructor; allow it
    # only for the stand-ins
    if cls not in (_ChumpyArray, _SparseMatrix):
        raise UnsafePickleError(f"refusing to reconstruct {cls!r}")
    return object.__new__(cls)


class _SmplUnpickler(SafeUnpickler):
    def find_class(self, module, name):
        module, name = self.python3_name(module, name)
        if module == "chumpy" or module.startswith("chumpy."):
            return _ChumpyArray
        if module.startswith("scipy.sparse") and name in ("csc_matrix", "csr_matrix"):
            return _SparseMatrix
        if (module, name) == ("copyreg", "_reconstructor"):
            return _reconstructor
        if (module, name) == ("builtins", "object"):
            return object
        return super().find_class(module, name)


def _to_array(obj, key, path):
    if isinstance(obj, _ChumpyArray):
        if "x" not in obj.state:
            raise BodyModelError(f"{path}: '{key}' is a chumpy expression, not a stored array; "
                                 "only chumpy arrays (Ch) are supported")
        return np.asarray(obj.state["x"])
    if isinstance(obj, _SparseMatrix):
        st = obj.state
        shape = tuple(st.get("_shape", st.get("shape", ())))
        fmt = st.get("format", "csc")
        data, indices, indptr = (np.asarray(st[k]) for k in ("data", "indices", "indptr"))
        dense = np.zeros(shape)
        for major in range(len(indptr) - 1):
            sl = slice(indptr[major], indptr[major + 1])
            if fmt == "csc":
                dense[indices[sl], major] = data[sl]
            else:
                dense[major, indices[sl]] = data[sl]
        return dense
    return obj


def _load_smpl_pickle(path):
    with open(path, "rb") as f:
        try:
            data = _SmplUnpickler(f, source=str(path)).load()
        except UnsafePickleError:
            raise
        except (pickle.UnpicklingError, EOFError, AttributeError, KeyError, TypeError) as e:
            raise BodyModelError(f"{path}: not a readable SMPL pickle ({e})") from None
    if not isinstance(data, dict):
        raise BodyModelError(f"{path}: expected a dict of SMPL arrays, got {type(data).__name__}")
    return {k: _to_array(v, k, path) for k, v in data.items()}


def _skinning_transforms(R, J):
    """Local rotations (B, 24, 3, 3) and rest joints (B or 1, 24, 3) -> the transforms (B, 24,
    4, 4) taking rest-pose points to posed ones, and the posed joints (B, 24, 3); numpy arrays
    or torch tensors."""
    G, joints = forward_kinematics(R, J)
    t = joints - (G @ J[..., None])[..., 0]
    if isinstance(R, np.ndarray):
        A = np.zeros(R.shape[:2] + (4, 4), dtype=R.dtype)
        A[..., :3, :3], A[..., :3, 3], A[..., 3, 3] = G, t, 1.0
        return A, joints
    import torch

    A = torch.cat([torch.cat([G, t[..., None]], -1),
                   torch.tensor([0.0, 0.0, 0.0, 1.0]).expand(R.shape[0], NUM_JOINTS, 1, 4)], -2)
    return A, joints
