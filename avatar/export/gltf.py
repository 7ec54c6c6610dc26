"""Animated, skinned glTF 2.0 binary (.glb): the body, SMPL's 24-joint skeleton, and motions.

What the file holds (glTF's axes are SMPL's: Y up, metres, the body facing +Z):

1. the body mesh in its rest (bind) pose, shaped by `betas` when the body has a shape space:
   POSITION, NORMAL, COLOR_0 (the default avatar's segment colours, linear; one skin tone for
   bodies without segments), JOINTS_0 / WEIGHTS_0 (each vertex's 4 largest skinning weights,
   renormalised: glTF's one set of four), triangle indices;
2. a skin over 24 joint nodes named as SMPL names them (`bridge.skeleton.JOINT_NAMES`), each
   translated from its parent by the rest skeleton's bone and not rotated, with inverse bind
   matrices translate(−rest joint). The mesh node carries no transform (glTF's rule for
   skinned nodes); the skeleton's root is the `pelvis` node;
3. one animation per motion: a LINEAR rotation channel per joint (unit quaternions, x, y, z,
   w as glTF orders them, the motion's local SMPL rotations) and the pelvis' translation
   (rest pelvis + SMPL `transl`), keyed at the motion's own frame times t / fps.

Pose blend shapes (SMPL's posedirs) have no glTF form and are left out: importers get linear
blend skinning with four weights, which `tests/avatar/test_gltf.py` holds to our own LBS.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from bridge.errors import UsageError
from bridge.motion import Motion
from bridge.outputs import atomic_output, check_file_target
from bridge.rotations import axis_angle_to_quat
from bridge.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS

from avatar.body.model import SEGMENT_COLOURS, SEGMENT_NAMES, BodyModel
from avatar.body.motion import body_trans
from avatar.body.surface import vertex_normals

GLB_MAGIC, JSON_CHUNK, BIN_CHUNK = 0x46546C67, 0x4E4F534A, 0x004E4942
FLOAT, UBYTE, UINT = 5126, 5121, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
INFLUENCES = 4  # glTF's JOINTS_0 / WEIGHTS_0 hold four per vertex


def _segment_colours(body: BodyModel) -> np.ndarray:
    """(V, 4) linear RGBA vertex colours: the default avatar's palette by segment."""
    if body.arrays["segments"] is None:
        srgb = np.tile(SEGMENT_COLOURS["skin"], (body.num_vertices, 1))
    else:
        srgb = np.array([SEGMENT_COLOURS[n] for n in SEGMENT_NAMES])[body.arrays["segments"]]
    return np.concatenate([np.asarray(srgb, np.float64) ** 2.2, np.ones((len(srgb), 1))], 1)


def top_weights(weights: np.ndarray, k: int = INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """Each row's k largest weights, renormalised to sum to 1: (joints (V, k) uint8, weights (V, k)
    float32), joints in descending weight order."""
    order = np.argsort(-weights, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(weights, order, 1)
    w = w / np.maximum(w.sum(1, keepdims=True), 1e-12)
    return order.astype(np.uint8), w.astype(np.float32)


class _Buffer:
    """The binary chunk: views and accessors appended one array at a time, 4-byte aligned."""

    def __init__(self, binary: bytes = b"", views=(), accessors=()):
        """Empty, or an existing file's chunk, views and accessors to append to."""
        self.parts = [binary + b"\0" * ((-len(binary)) % 4)] if binary else []
        self.length = sum(len(p) for p in self.parts)
        self.views, self.accessors = [dict(v) for v in views], [dict(a) for a in accessors]

    def add(self, array: np.ndarray, kind: str, component: int, target: int | None = None,
            bounds: bool = False, normalized: bool = False) -> int:
        data = np.ascontiguousarray(array).tobytes()
        view = {"buffer": 0, "byteOffset": self.length, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        pad = (-len(data)) % 4
        self.parts.append(data + b"\0" * pad)
        self.length += len(data) + pad
        acc = {"bufferView": len(self.views) - 1, "componentType": component, "count": int(array.shape[0]),
               "type": kind}
        if normalized:
            acc["normalized"] = True
        if bounds:
            flat = array.reshape(array.shape[0], -1)
            acc["min"] = [float(v) for v in flat.min(0)]
            acc["max"] = [float(v) for v in flat.max(0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def add_animation(buf: _Buffer, name: str, fps: float, rotations: dict, node: int, translations) -> dict:
    """A glTF animation of LINEAR keys at `fps`, its arrays appended to `buf`: rotations
    {node: unit quaternions (T, 4), w, x, y, z} and one `node`'s translations (T, 3)."""
    T = len(translations)
    times = buf.add((np.arange(T) / fps).astype(np.float32), "SCALAR", FLOAT, bounds=True)
    samplers, channels = [], []
    tracks = [(n, "rotation", "VEC4", q[:, [1, 2, 3, 0]]) for n, q in rotations.items()]  # -> x, y, z, w
    for target, path, kind, values in tracks + [(node, "translation", "VEC3", translations)]:
        values = np.array(values, dtype=np.float64)
        if path == "rotation":  # q and -q are one rotation: keep each track on one hemisphere, so that
            # interpolating between keys (component-wise in some players) takes the short way
            flip = np.cumsum((values[1:] * values[:-1]).sum(-1) < 0) % 2 == 1
            values[1:][flip] *= -1
        samplers.append({"input": times, "output": buf.add(values.astype(np.float32), kind, FLOAT),
                         "interpolation": "LINEAR"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": target, "path": path}})
    return {"name": name, "samplers": samplers, "channels": channels}


def gltf_document(body: BodyModel, motions: list[tuple[str, Motion]], betas=None) -> tuple[dict, bytes]:
    """The glTF JSON and binary buffer for `body` (shaped by `betas`) and named motions."""
    buf = _Buffer()
    # 1. The mesh at rest.
    v, J = body.rest_shape(None if betas is None else np.asarray(betas, dtype=np.float32)[None])
    v, J = v[0].astype(np.float64), J[0].astype(np.float64)
    faces = body.arrays["faces"]
    normals = vertex_normals(v, faces)
    joints4, weights4 = top_weights(body.arrays["weights"].astype(np.float64))
    attributes = {
        "POSITION": buf.add(v.astype(np.float32), "VEC3", FLOAT, ARRAY_BUFFER, bounds=True),
        "NORMAL": buf.add(normals.astype(np.float32), "VEC3", FLOAT, ARRAY_BUFFER),
        "COLOR_0": buf.add(_segment_colours(body).astype(np.float32), "VEC4", FLOAT, ARRAY_BUFFER),
        "JOINTS_0": buf.add(joints4, "VEC4", UBYTE, ARRAY_BUFFER),
        "WEIGHTS_0": buf.add(weights4, "VEC4", FLOAT, ARRAY_BUFFER),
    }
    indices = buf.add(faces.astype(np.uint32).reshape(-1), "SCALAR", UINT, ELEMENT_ARRAY_BUFFER)
    # 2. The skeleton: node 0 the mesh, nodes 1..24 the joints.
    offsets = J - np.where(np.arange(NUM_JOINTS)[:, None] == 0, 0.0, J[list((0,) + PARENTS[1:])])
    nodes = [{"name": body.name, "mesh": 0, "skin": 0}]
    for j in range(NUM_JOINTS):
        node = {"name": JOINT_NAMES[j], "translation": [float(x) for x in offsets[j]]}
        children = [c + 1 for c in range(NUM_JOINTS) if PARENTS[c] == j]
        if children:
            node["children"] = children
        nodes.append(node)
    ibm = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    ibm[:, :3, 3] = -J
    ibm = buf.add(ibm.transpose(0, 2, 1).reshape(NUM_JOINTS, 16).astype(np.float32), "MAT4", FLOAT)
    # 3. One animation per motion.
    animations = []
    for name, motion in motions:
        quats = axis_angle_to_quat(np.asarray(motion.poses, np.float64))
        rotations = {j + 1: quats[:, j] for j in range(NUM_JOINTS)}
        animations.append(add_animation(buf, name, motion.fps, rotations, 1, J[0] + body_trans(motion, body)))
    from importlib.metadata import PackageNotFoundError, version

    try:
        generator = f"motion2avatar {version('motion2avatar')}"
    except PackageNotFoundError:
        generator = "motion2avatar"
    doc = {
        "asset": {"version": "2.0", "generator": generator},
        "scene": 0,
        "scenes": [{"name": "motion2avatar", "nodes": [0, 1]}],
        "nodes": nodes,
        "meshes": [{"name": body.name, "primitives": [{"attributes": attributes, "indices": indices,
                                                       "material": 0, "mode": 4}]}],
        "materials": [{"name": "segments (vertex colours)", "pbrMetallicRoughness": {
            "baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.8}}],
        "skins": [{"name": "SMPL", "joints": list(range(1, NUM_JOINTS + 1)), "skeleton": 1,
                   "inverseBindMatrices": ibm}],
        "animations": animations,
        "buffers": [{"byteLength": buf.length}],
        "bufferViews": buf.views,
        "accessors": buf.accessors,
    }
    return doc, b"".join(buf.parts)


def glb_bytes(doc: dict, binary: bytes) -> bytes:
    """The GLB container: a 12-byte header, the JSON chunk (space-padded), the BIN chunk."""
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * ((-len(text)) % 4)
    binary += b"\0" * ((-len(binary)) % 4)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return (struct.pack("<III", GLB_MAGIC, 2, total) + struct.pack("<II", len(text), JSON_CHUNK) + text
            + struct.pack("<II", len(binary), BIN_CHUNK) + binary)


def read_glb(path) -> tuple[dict, bytes]:
    """(JSON, BIN chunk) of a .glb; ValueError when the container is not one."""
    data = Path(path).read_bytes()
    if len(data) < 20:
        raise ValueError(f"{path}: too short for a GLB file")
    magic, ver, total = struct.unpack_from("<III", data)
    if magic != GLB_MAGIC or ver != 2 or total != len(data):
        raise ValueError(f"{path}: not a glTF 2.0 binary (magic {magic:#x}, version {ver}, length {total})")
    n, kind = struct.unpack_from("<II", data, 12)
    if kind != JSON_CHUNK:
        raise ValueError(f"{path}: the first chunk is not JSON")
    doc = json.loads(data[20:20 + n])
    binary = b""
    if 20 + n < len(data):
        m, kind = struct.unpack_from("<II", data, 20 + n)
        binary = data[28 + n:28 + n + m] if kind == BIN_CHUNK else b""
    return doc, binary


def _uri_bytes(uri: str, folder: Path) -> bytes:
    if uri.startswith("data:"):
        import base64

        head, _, data = uri.partition(",")
        return base64.b64decode(data) if head.endswith(";base64") else data.encode()
    from urllib.parse import unquote

    return (folder / unquote(uri)).read_bytes()


def read_gltf(path) -> tuple[dict, bytes]:
    """(JSON, one binary chunk) of a .gltf, as read_glb gives a .glb's: its buffers (external
    files beside it or data: URIs) laid end to end in one, and its images' files (or data:
    URIs) moved into it as buffer views, so that it is written back as one self-contained .glb.
    ValueError (or OSError for a missing file) when it cannot be read."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not glTF JSON ({e})") from None
    if not isinstance(doc, dict) or str(doc.get("asset", {}).get("version", "")).split(".")[0] != "2":
        raise ValueError(f"{path}: not a glTF 2.0 document (asset.version is not 2.x)")
    chunk, starts = bytearray(), []
    for b in doc.get("buffers", []):
        starts.append(len(chunk))
        chunk += _uri_bytes(b["uri"], path.parent)[:b["byteLength"]] if "uri" in b else b""
        chunk += b"\0" * (-len(chunk) % 4)
    views = doc.setdefault("bufferViews", [])
    for v in views:
        v["byteOffset"] = v.get("byteOffset", 0) + starts[v.get("buffer", 0)]
        v["buffer"] = 0
    for image in doc.get("images", []):
        if "uri" not in image:
            continue
        uri = image.pop("uri")
        data = _uri_bytes(uri, path.parent)
        if uri.startswith("data:"):
            image.setdefault("mimeType", uri[5:].split(";")[0].split(",")[0])
        else:
            image.setdefault("mimeType", "image/jpeg" if uri.lower().endswith((".jpg", ".jpeg")) else "image/png")
        image["bufferView"] = len(views)
        views.append({"buffer": 0, "byteOffset": len(chunk), "byteLength": len(data)})
        chunk += data + b"\0" * (-len(data) % 4)
    doc["buffers"] = [{"byteLength": len(chunk)}] if chunk else []
    return doc, bytes(chunk)


def accessor(doc: dict, binary: bytes, index: int) -> np.ndarray:
    """An accessor's data as a numpy array (count, components)."""
    a = doc["accessors"][index]
    view = doc["bufferViews"][a["bufferView"]]
    dtype = {FLOAT: np.float32, UBYTE: np.uint8, UINT: np.uint32, 5123: np.uint16}[a["componentType"]]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a["type"]]
    start = view.get("byteOffset", 0) + a.get("byteOffset", 0)
    arr = np.frombuffer(binary, dtype, a["count"] * width, start)
    return arr.reshape(a["count"], width)


def save_gltf(motions: list[tuple[str, Motion]], body: BodyModel, out, betas=None, inputs=()) -> Path:
    """Write the motions (name, Motion) on `body` as one animated .glb, atomically; `inputs`:
    paths the output must not be."""
    out = check_file_target(Path(out), inputs)
    doc, binary = gltf_document(body, motions, betas)
    with atomic_output(out) as tmp:
        tmp.write_bytes(glb_bytes(doc, binary))
    return out


ANIMATION_FORMATS = (".glb", ".fbx")


def save_animation(motions: list[tuple[str, Motion]], body: BodyModel, out, betas=None, inputs=()) -> Path:
    """The motions on `body` as one animated file by OUT's extension: .glb, or .fbx through
    Blender (`avatar.export.fbx`), atomically."""
    import shutil
    import tempfile

    out = Path(out)
    ext = out.suffix.lower()
    if ext not in ANIMATION_FORMATS:
        raise UsageError(f"{out}: expected an animation extension ({', '.join(ANIMATION_FORMATS)})")
    if ext == ".glb":
        return save_gltf(motions, body, out, betas, inputs)
    from avatar.export.fbx import blender_python, glb_to_fbx

    blender_python()  # before any work: a missing extra is a one-line error
    out = check_file_target(out, inputs)
    with tempfile.TemporaryDirectory(prefix="m2a-fbx-") as work:
        glb = Path(work) / "motion.glb"
        save_gltf(motions, body, glb, betas)
        glb_to_fbx(glb, Path(work) / "motion.fbx", motions[0][1].fps)
        with atomic_output(out) as tmp:
            shutil.copyfile(Path(work) / "motion.fbx", tmp)
    return out
