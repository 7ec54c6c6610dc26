"""avatar.body.model: SMPL's forward pass, the chumpy-free SMPL loader, and bad input."""

from __future__ import annotations

import pickle
import sys
import types

import numpy as np
import pytest
import torch

from avatar.body.model import BodyModel, BodyModelError
from bridge.skeleton import NEUTRAL_REST_JOINTS, PARENTS, pose_joints

PER_JOINT = 6  # vertices per joint in the synthetic body


def synthetic_smpl(seed=0, num_betas=10):
    """A small body in SMPL's layout: 6 vertices around each neutral joint, weighted to that
    joint and its parent, a regressor averaging each joint's cluster, random blend shapes."""
    rng = np.random.default_rng(seed)
    J = np.asarray(NEUTRAL_REST_JOINTS, dtype=np.float64)
    offsets = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]) * 0.03
    v = (J[:, None, :] + offsets[None]).reshape(-1, 3)
    V = v.shape[0]
    owner = np.repeat(np.arange(24), PER_JOINT)
    weights = np.zeros((V, 24))
    share = rng.uniform(0.0, 0.4, V)
    weights[np.arange(V), owner] = 1 - share
    parent = np.array([max(PARENTS[j], 0) for j in owner])
    weights[np.arange(V), parent] += share
    regressor = np.zeros((24, V))
    regressor[owner, np.arange(V)] = 1.0 / PER_JOINT
    faces = np.array([[j * 6 + a, j * 6 + b, j * 6 + c] for j in range(24) for a, b, c in ((0, 2, 4), (1, 3, 5))])
    return {
        "v_template": v,
        "f": faces.astype(np.uint32),
        "weights": weights,
        "J_regressor": regressor,
        "kintree_table": np.array([[4294967295] + list(PARENTS[1:]), list(range(24))], dtype=np.int64),
        "shapedirs": rng.normal(0, 0.01, (V, 3, num_betas)),
        "posedirs": rng.normal(0, 0.001, (V, 3, 207)),
        "bs_style": "lbs",
    }


def model(**kw):
    d = synthetic_smpl(**kw)
    return BodyModel._from_smpl_dict(d, "synthetic", "synthetic SMPL")


def random_poses(B, scale=0.6, seed=1):
    return torch.from_numpy(np.random.default_rng(seed).normal(0, scale, (B, 24, 3))).float()


def numpy_lbs(d, poses, trans, betas):
    """SMPL's forward pass written out independently with numpy loops (float64)."""
    v = d["v_template"] + d["shapedirs"][..., :len(betas)] @ betas
    J = d["J_regressor"] @ v

    def rodrigues(r):
        a = np.linalg.norm(r)
        if a < 1e-12:
            return np.eye(3)
        k = r / a
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K

    R = [rodrigues(p) for p in poses]
    feature = np.concatenate([(R[j] - np.eye(3)).ravel() for j in range(1, 24)])
    v = v + d["posedirs"] @ feature
    G = [None] * 24
    for j in range(24):
        local = np.eye(4)
        local[:3, :3] = R[j]
        local[:3, 3] = J[j] - (J[PARENTS[j]] if j else 0)
        G[j] = local if j == 0 else G[PARENTS[j]] @ local
    A = []
    for j in range(24):
        a = G[j].copy()
        a[:3, 3] -= G[j][:3, :3] @ J[j]
        A.append(a)
    out = np.zeros_like(v)
    for i in range(v.shape[0]):
        T = sum(d["weights"][i, j] * A[j] for j in range(24))
        out[i] = T[:3, :3] @ v[i] + T[:3, 3]
    return out + trans, np.array([g[:3, 3] for g in G]) + trans


def test_zero_pose_returns_template():
    body = model()
    out = body.forward(torch.zeros(2, 24, 3))
    torch.testing.assert_close(out.vertices, body.v_template.expand(2, -1, -1))
    torch.testing.assert_close(out.joints, body.rest_joints.expand(2, -1, -1))
    torch.testing.assert_close(out.transforms, torch.eye(4).expand(2, 24, 4, 4))


def test_matches_independent_numpy_lbs():
    d = synthetic_smpl()
    body = BodyModel._from_smpl_dict(d, "synthetic", "synthetic SMPL")
    poses = random_poses(3)
    trans = torch.tensor([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    betas = torch.from_numpy(np.random.default_rng(4).normal(0, 1, (3, 6))).float()
    out = body.forward(poses, trans, betas)
    for b in range(3):
        verts, joints = numpy_lbs(d, poses[b].double().numpy(), trans[b].numpy(), betas[b].double().numpy())
        np.testing.assert_allclose(out.vertices[b].numpy(), verts, atol=2e-6)
        np.testing.assert_allclose(out.joints[b].numpy(), joints, atol=2e-6)


def test_joints_agree_with_bridge_forward_kinematics():
    body = model()
    poses, trans = random_poses(4), torch.randn(4, 3)
    betas = torch.randn(4, 10) * 0.5
    out = body.forward(poses, trans, betas)
    _, J = body.shape(betas)
    torch.testing.assert_close(out.joints, pose_joints(poses, J, trans), atol=1e-5, rtol=0)


def test_rotating_a_joint_moves_only_its_subtree():
    body = model()
    left_elbow = 18
    subtree = {left_elbow}
    for j in range(24):
        if PARENTS[j] in subtree:
            subtree.add(j)
    poses = torch.zeros(1, 24, 3)
    # an axis off the clusters' offsets: a point on the axis through the joint would not move
    poses[0, left_elbow] = torch.tensor([0.4, 1.1, 0.6])
    body.posedirs = None  # pose blend shapes move everything a little: test skinning alone
    moved = (body.forward(poses).vertices[0] - body.v_template).norm(dim=-1) > 1e-6
    weighted = body.weights[:, sorted(subtree)].sum(-1) > 0
    assert moved.any()
    assert torch.equal(moved, weighted)


def test_differentiable():
    body = model()
    poses = random_poses(2).requires_grad_()
    betas = torch.zeros(2, 10, requires_grad=True)
    body.forward(poses, None, betas).vertices.square().sum().backward()
    assert torch.isfinite(poses.grad).all() and poses.grad.abs().sum() > 0
    assert betas.grad.abs().sum() > 0


# --- files --------------------------------------------------------------------------------


@pytest.fixture
def fake_chumpy(monkeypatch):
    """A class that pickles exactly like chumpy.ch.Ch (its state: a dict holding the array as
    'x'), registered under chumpy's module name while the test writes its file."""

    def __init__(self, x):
        self.x = x
        self._dirty_vars = set()

    def __getstate__(self):
        return {"x": self.x, "_dirty_vars": self._dirty_vars}

    Ch = type("Ch", (), {"__init__": __init__, "__getstate__": __getstate__, "__module__": "chumpy.ch"})
    ch = types.ModuleType("chumpy.ch")
    ch.Ch = Ch
    monkeypatch.setitem(sys.modules, "chumpy", types.ModuleType("chumpy"))
    monkeypatch.setitem(sys.modules, "chumpy.ch", ch)
    return Ch


@pytest.mark.parametrize("protocol", [1, 2])
def test_loads_smpl_pickle_without_chumpy(tmp_path, fake_chumpy, protocol):
    sparse = pytest.importorskip("scipy.sparse")
    d = synthetic_smpl()
    stored = dict(d)
    stored["shapedirs"] = fake_chumpy(d["shapedirs"])
    stored["weights"] = fake_chumpy(d["weights"])
    stored["J_regressor"] = sparse.csc_matrix(d["J_regressor"])
    path = tmp_path / "basicModel_neutral_lbs_10_207_0_v1.0.0.pkl"
    with open(path, "wb") as f:
        pickle.dump(stored, f, protocol=protocol)
    body = BodyModel.from_smpl(path, gender="neutral")
    np.testing.assert_allclose(body.J_regressor.numpy(), d["J_regressor"], atol=1e-7)
    np.testing.assert_allclose(body.shapedirs.numpy(), d["shapedirs"], atol=1e-7)
    np.testing.assert_allclose(body.arrays["weights"], d["weights"], atol=1e-7)
    assert body.num_betas == 10 and body.name == "SMPL neutral"
    poses = random_poses(1)
    ref = model().forward(poses)
    torch.testing.assert_close(body.forward(poses).vertices, ref.vertices)


def test_loads_smplx_style_npz(tmp_path):
    d = synthetic_smpl(num_betas=16)
    path = tmp_path / "SMPL_NEUTRAL.npz"
    np.savez(path, **{k: v for k, v in d.items()})
    body = BodyModel.from_smpl(path)
    assert body.num_betas == 16
    out = body.forward(random_poses(2), None, torch.ones(2, 16) * 0.1)
    assert out.vertices.shape == (2, 24 * PER_JOINT, 3)
    with pytest.raises(BodyModelError, match="17 betas given, the model holds 16"):
        body.forward(random_poses(1), None, torch.zeros(1, 17))


def test_pickle_that_runs_code_is_refused(tmp_path):
    from bridge.safe_pickle import UnsafePickleError

    class Evil:
        def __reduce__(self):
            import os
            return (os.system, ("echo pwned",))

    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"v_template": Evil()}))
    with pytest.raises(UnsafePickleError, match="system"):
        BodyModel.from_smpl(path)


def test_bad_files_and_arguments(tmp_path):
    d = synthetic_smpl()
    del d["J_regressor"]
    path = tmp_path / "broken.npz"
    np.savez(path, **d)
    with pytest.raises(BodyModelError, match="missing key.*J_regressor"):
        BodyModel.from_smpl(path)
    with pytest.raises(BodyModelError, match="no such file"):
        BodyModel.from_smpl(tmp_path / "absent.pkl")
    body = model()
    with pytest.raises(BodyModelError, match=r"poses must have shape \(B, 24, 3\)"):
        body.forward(torch.zeros(2, 23, 3))
    with pytest.raises(BodyModelError, match="poses has non-finite"):
        body.forward(torch.full((1, 24, 3), float("nan")))
    with pytest.raises(BodyModelError, match="trans must be"):
        body.forward(torch.zeros(2, 24, 3), torch.zeros(3, 3))


# --- the embedded default body ------------------------------------------------------------


@pytest.fixture(scope="module")
def default_body():
    return BodyModel.default()


def test_default_body_is_a_t_pose_human(default_body):
    body = default_body
    assert body.num_vertices == 13718 and body.num_betas == 0
    J = body.rest_joints
    for shoulder, elbow in ((16, 18), (17, 19)):
        bone = J[elbow] - J[shoulder]
        assert torch.rad2deg(torch.asin(bone[1].abs() / bone.norm())) < 5  # horizontal
    assert J[18, 0] > J[16, 0] > 0 and J[19, 0] < J[17, 0] < 0  # left arm on +X
    height = body.v_template[:, 1].max() - body.v_template[:, 1].min()
    assert 1.55 < height < 1.90
    # faces +Z: toes ahead of the ankles, the nose ahead of the head joint
    assert (J[[10, 11], 2] > J[[7, 8], 2] + 0.05).all()
    face = body.v_template[(body.v_template[:, 1] - J[15, 1]).abs() < 0.05]
    assert face[:, 2].max() > J[15, 2] + 0.08


def test_default_body_weights_and_segments(default_body):
    W = default_body.weights
    torch.testing.assert_close(W.sum(1), torch.ones(W.shape[0]), atol=1e-5, rtol=0)
    assert (W >= 0).all() and (W.max(0).values > 0.3).all()  # every joint column used
    from avatar.body.model import SEGMENT_NAMES
    counts = torch.bincount(default_body.segments, minlength=len(SEGMENT_NAMES))
    assert (counts > 100).all()
    shoes = default_body.v_template[default_body.segments == SEGMENT_NAMES.index("shoes")]
    assert shoes[:, 1].max() < default_body.rest_joints[[7, 8], 1].max() + 0.1


def test_default_body_canonical_poses(default_body):
    body = default_body
    J = body.rest_joints
    poses = torch.zeros(2, 24, 3)
    poses[0, 18] = torch.tensor([0.0, -torch.pi / 2, 0.0])  # left elbow bent 90°, forearm forward
    poses[1, 1] = torch.tensor([-torch.pi / 2, 0.0, 0.0])  # left thigh raised forward
    out = body.forward(poses)
    forearm = (J[20] - J[18]).norm()
    torch.testing.assert_close(out.joints[0, 20], J[18] + forearm * torch.tensor([0.0, 0.0, 1.0]),
                               atol=1e-5, rtol=0)
    knee, thigh = out.joints[1, 4], J[4] - J[1]
    R_x = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # −90° about X
    torch.testing.assert_close(knee, J[1] + R_x @ thigh, atol=1e-5, rtol=0)
    assert abs(knee[1] - J[1, 1]) < 0.05 and knee[2] - J[1, 2] > 0.3  # knee forward, hip high
    # the rest of the body did not move
    torch.testing.assert_close(out.joints[0, :18], J[:18], atol=1e-6, rtol=0)
    lower = body.weights[:, [0, 3, 6, 9, 12, 15]].sum(1) > 0.999
    torch.testing.assert_close(out.vertices[0, lower], body.v_template[lower], atol=1e-6, rtol=0)


def test_default_body_rejects_betas(default_body):
    with pytest.raises(BodyModelError, match="no shape space"):
        default_body.forward(torch.zeros(1, 24, 3), None, torch.zeros(1, 10))
