"""Which bone of another humanoid skeleton is which SMPL joint: one table of the naming
conventions in use, read in both directions (other skeletons into SMPL when reading their
BVH; SMPL onto other skeletons when retargeting).

A bone "is" an SMPL joint when the bone's head (its joint) sits where SMPL's joint does:
Mixamo's ``LeftUpLeg`` starts at the hip, so it is ``left_hip``; its ``LeftLeg`` starts at
the knee. Names are compared after :func:`normalise` (case, separators and the rig's prefix
dropped), so ``mixamorig:LeftUpLeg``, ``LeftUpLeg`` and ``leftupleg`` are one name.

Conventions (:data:`CONVENTIONS`), each SMPL joint with the names it goes by there:

=============  ==============================================================================
``smpl``       SMPL's official names (``Pelvis``, ``L_Hip`` ...) and this tool's (``left_hip``)
``mixamo``     Mixamo and HumanIK (``Hips``, ``LeftUpLeg``, ``LeftArm`` ...), MoMask's template
``cmu``        the CMU mocap BVH conversions (``LHipJoint``, ``LowerBack``, ``Neck1`` ...)
``unity``      Unity's humanoid and VRM's humanoid bones (``LeftUpperLeg``, ``Chest`` ...)
``unreal``     the Unreal mannequin (``pelvis``, ``thigh_l``, ``spine_01`` ...)
``rigify``     Blender's Rigify metarig and its ``DEF-`` bones (``spine``, ``thigh.L`` ...)
``cc``         Character Creator / iClone (``CC_Base_L_Thigh`` ...)
=============  ==============================================================================

A skeleton none of these names gets :func:`match`'s fallback: name fragments (thigh / upper
leg, shin / calf / lower leg, forearm / lower arm ...), the side from the name, and the chain
from the hips down or out. SMPL's three spine joints are named only where a convention has
three spine bones; otherwise they are spread over the skeleton's own spine chain by
:func:`spine_points`.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field

import numpy as np

from bridge.errors import MotionFormatError
from bridge.skeleton import JOINT_NAMES, NEUTRAL_REST_JOINTS

__all__ = ["CONVENTIONS", "REQUIRED", "SkeletonMap", "match", "normalise", "load_map", "spine_points"]

_J = {name: j for j, name in enumerate(JOINT_NAMES)}
# Joints a body motion cannot do without. The rest are optional: the spine joints are spread
# over the chain, collars, feet, neck, head and hands are placed from their neighbours.
REQUIRED = tuple(_J[n] for n in ("pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
                                 "right_ankle", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
                                 "left_wrist", "right_wrist"))
SPINE = (_J["spine1"], _J["spine2"], _J["spine3"])


def _sided(table: dict) -> dict:
    """{joint: names} from {"left_X": names with "{s}"/"{S}"/"{side}" for the side}; both sides."""
    out = {}
    for joint, names in table.items():
        if joint.startswith("left_"):
            for side, s, S, word in (("left", "l", "L", "Left"), ("right", "r", "R", "Right")):
                out[side + joint[4:]] = tuple(n.format(s=s, S=S, side=word) for n in names)
        else:
            out[joint] = tuple(names)
    return out


CONVENTIONS = {
    "smpl": _sided({
        "pelvis": ("Pelvis", "pelvis"), "left_hip": ("{S}_Hip", "{side}_hip"), "spine1": ("Spine1", "Torso"),
        "left_knee": ("{S}_Knee", "{side}_knee"), "spine2": ("Spine2", "Spine"),
        "left_ankle": ("{S}_Ankle", "{side}_ankle"), "spine3": ("Spine3", "Chest"),
        "left_foot": ("{S}_Foot", "{S}_Toe", "{side}_foot"), "neck": ("Neck",),
        "left_collar": ("{S}_Collar", "{S}_Thorax", "{side}_collar"), "head": ("Head",),
        "left_shoulder": ("{S}_Shoulder", "{side}_shoulder"), "left_elbow": ("{S}_Elbow", "{side}_elbow"),
        "left_wrist": ("{S}_Wrist", "{side}_wrist"), "left_hand": ("{S}_Hand", "{side}_hand", "{side}_palm"),
    }),
    "mixamo": _sided({
        "pelvis": ("Hips",), "left_hip": ("{side}UpLeg",), "spine1": ("Spine",), "left_knee": ("{side}Leg",),
        "spine2": ("Spine1",), "left_ankle": ("{side}Foot",), "spine3": ("Spine2",),
        "left_foot": ("{side}ToeBase", "{side}Toe"), "neck": ("Neck",), "left_collar": ("{side}Shoulder",),
        "head": ("Head",), "left_shoulder": ("{side}Arm",), "left_elbow": ("{side}ForeArm",),
        "left_wrist": ("{side}Hand",), "left_hand": ("{side}HandMiddle1",),
    }),
    "cmu": _sided({
        "pelvis": ("Hips",), "left_hip": ("{side}UpLeg",), "left_knee": ("{side}Leg",),
        "left_ankle": ("{side}Foot",), "left_foot": ("{side}ToeBase",), "neck": ("Neck",),
        "left_collar": ("{side}Shoulder",), "head": ("Head",), "left_shoulder": ("{side}Arm",),
        "left_elbow": ("{side}ForeArm",), "left_wrist": ("{side}Hand",), "left_hand": ("{side}FingerBase",),
    }),
    "unity": _sided({
        "pelvis": ("Hips",), "left_hip": ("{side}UpperLeg",), "left_knee": ("{side}LowerLeg",),
        "left_ankle": ("{side}Foot",), "left_foot": ("{side}Toes",), "neck": ("Neck",),
        "left_collar": ("{side}Shoulder",), "head": ("Head",), "left_shoulder": ("{side}UpperArm",),
        "left_elbow": ("{side}LowerArm",), "left_wrist": ("{side}Hand",),
    }),
    "unreal": _sided({
        "pelvis": ("pelvis",), "left_hip": ("thigh_{s}",), "left_knee": ("calf_{s}",), "left_ankle": ("foot_{s}",),
        "left_foot": ("ball_{s}",), "neck": ("neck_01",), "left_collar": ("clavicle_{s}",), "head": ("head",),
        "left_shoulder": ("upperarm_{s}",), "left_elbow": ("lowerarm_{s}",), "left_wrist": ("hand_{s}",),
    }),
    "rigify": _sided({
        "pelvis": ("spine",), "left_hip": ("thigh.{S}",), "left_knee": ("shin.{S}",), "left_ankle": ("foot.{S}",),
        "left_foot": ("toe.{S}",), "neck": ("spine.004",), "left_collar": ("shoulder.{S}",), "head": ("spine.006",),
        "left_shoulder": ("upper_arm.{S}",), "left_elbow": ("forearm.{S}",), "left_wrist": ("hand.{S}",),
    }),
    "cc": _sided({
        "pelvis": ("CC_Base_Hip",), "left_hip": ("CC_Base_{S}_Thigh",), "left_knee": ("CC_Base_{S}_Calf",),
        "left_ankle": ("CC_Base_{S}_Foot",), "left_foot": ("CC_Base_{S}_ToeBase",), "neck": ("CC_Base_NeckTwist01",),
        "left_collar": ("CC_Base_{S}_Clavicle",), "head": ("CC_Base_Head",),
        "left_shoulder": ("CC_Base_{S}_Upperarm",), "left_elbow": ("CC_Base_{S}_Forearm",),
        "left_wrist": ("CC_Base_{S}_Hand",),
    }),
}
# Names only one convention has, which settle a tie between conventions that share the rest
# (Mixamo's Spine is SMPL's spine1; Rigify's spine is the pelvis).
_SIGNATURES = {"cmu": ("LowerBack", "LHipJoint", "Neck1"), "rigify": ("spine.001", "spine.004"),
               "cc": ("CC_Base_Hip",), "unreal": ("spine_01", "thigh_l"), "unity": ("LeftUpperLeg", "UpperChest")}

_PREFIXES = re.compile(r"^(mixamorig\d*[:_]|def[-_]|org[-_]|bip\d*[ _]|j_bip_[lcr]_|armature[|:])", re.IGNORECASE)


def normalise(name: str) -> str:
    """A bone name as the table compares it: the rig's prefix (``mixamorig:``, ``mixamorig1:``,
    ``DEF-``, ``ORG-``, ``Bip01 ``) dropped, lower case, no separators (`` _.:-``); the
    Character Creator prefix is kept, since its names need it."""
    return re.sub(r"[\s_.:\-|]", "", _PREFIXES.sub("", name.strip())).lower()


@dataclass
class SkeletonMap:
    """SMPL joint index -> bone index of another skeleton, and how it was found.

    Attributes:
        convention: a key of :data:`CONVENTIONS`, "names" (the fallback) or "map" (a --map file).
        bones: {SMPL joint index: bone index}.
        spine: bone indices of the skeleton's chain from the pelvis up to `spine_top`, pelvis
            first, where SMPL's spine joints are not all named (see :func:`spine_points`).
        spine_top: "neck", or "head" for a skeleton without a neck bone.
    """

    convention: str
    bones: dict = field(default_factory=dict)
    spine: tuple = ()
    spine_top: str = "neck"

    def describe(self) -> str:
        """One line: the convention, the bones mapped, and what is placed instead of found."""
        placed = [JOINT_NAMES[j] for j in range(22) if j not in self.bones and j not in REQUIRED]
        text = f"{self.convention} skeleton, {len(self.bones)} bones mapped to SMPL joints"
        if placed:
            text += f"; placed from their neighbours: {', '.join(placed)}"
        return text


def _first_per_joint(names, convention) -> dict:
    table = {normalise(n): i for i, n in enumerate(names)}
    out = {}
    for joint, options in CONVENTIONS[convention].items():
        for n in options:
            if normalise(n) in table:
                out[_J[joint]] = table[normalise(n)]
                break
    return out


# Fallback: fragments of a normalised name for each role, most specific first.
_FRAGMENTS = (
    ("left_elbow", ("forearm", "lowerarm", "elbow")), ("left_shoulder", ("upperarm", "humerus", "arm")),
    ("left_collar", ("clavicle", "collar", "shoulder")), ("left_wrist", ("hand", "wrist")),
    ("left_hip", ("thigh", "upperleg", "upleg", "femur", "hip")),
    ("left_knee", ("shin", "calf", "lowerleg", "knee", "tibia", "leg")), ("left_foot", ("toe", "ball")),
    ("left_ankle", ("foot", "ankle")),
)
# A side: the word (LeftArm, arm_left), a lone letter (L_Hip, thigh.L, upperarm_l, Bip01 L Thigh),
# or a capital letter before a capitalised word (LHipJoint).
_LEFT = re.compile(r"[Ll]eft|LEFT|(^|[^A-Za-z])[Ll]([^A-Za-z]|$)|^L(?=[A-Z])")
_RIGHT = re.compile(r"[Rr]ight|RIGHT|(^|[^A-Za-z])[Rr]([^A-Za-z]|$)|^R(?=[A-Z])")


def _side(name: str) -> str | None:
    left, right = bool(_LEFT.search(name)), bool(_RIGHT.search(name))
    return "left" if left and not right else "right" if right and not left else None


def _by_fragments(names, parents) -> dict:
    """Roles from name fragments and sides; of several bones with one role, the one nearest the
    root (a chain's twist segments and end bones come after it)."""
    depth = [0] * len(names)
    for i, p in enumerate(parents):
        depth[i] = depth[p] + 1 if p >= 0 else 0
    out = {}
    for i in sorted(range(len(names)), key=lambda k: depth[k]):
        core = normalise(names[i])
        side = _side(names[i])
        if side is None:
            for role, fragments in (("pelvis", ("hips", "pelvis")), ("neck", ("neck",)), ("head", ("head",))):
                if any(f in core for f in fragments) and _J[role] not in out:
                    out[_J[role]] = i
            continue
        for role, fragments in _FRAGMENTS:
            if any(f in core for f in fragments):
                j = _J[side + role[4:]]
                if j not in out:
                    out[j] = i
                break
    if _J["pelvis"] not in out and parents:
        out[_J["pelvis"]] = next(i for i, p in enumerate(parents) if p < 0)
    return out


def _chain(parents, top: int, bottom: int) -> tuple:
    """Bones from `bottom` up to `top` (an ancestor), returned top first; () if not an ancestor."""
    chain = [bottom]
    while chain[-1] != top:
        p = parents[chain[-1]]
        if p < 0:
            return ()
        chain.append(p)
    return tuple(reversed(chain))


def match(names, parents, *, overrides: dict | None = None, source: str = "skeleton",
          auto: bool = True) -> SkeletonMap:
    """The SMPL joints of a skeleton given by its bone `names` and `parents` (-1 for a root).

    The convention that names the most required joints wins (ties go to the one whose own
    signature names it has); below all of the required joints by name, the fragment fallback.
    `overrides` ({SMPL joint name: bone name}, a --map file's, see :func:`load_map`) replace
    what was found; with `auto` False they are the whole map (a VRM file's own humanoid map). A
    required joint that no rule finds raises MotionFormatError naming it and the bones there are.
    """
    names, parents = list(names), list(parents)
    normalised = {normalise(n) for n in names}
    best, best_key = None, None
    for convention in CONVENTIONS:
        bones = _first_per_joint(names, convention)
        signed = any(normalise(s) in normalised for s in _SIGNATURES.get(convention, ()))
        key = (sum(j in bones for j in REQUIRED), signed, len(bones))
        if best_key is None or key > best_key:
            best, best_key = SkeletonMap(convention, bones), key
    if best_key[0] < len(REQUIRED):
        fallback = _by_fragments(names, parents)
        if sum(j in fallback for j in REQUIRED) > best_key[0]:
            best = SkeletonMap("names", fallback)
    if overrides:
        best = SkeletonMap("map", dict(best.bones) if auto else {})
        index = {n: i for i, n in enumerate(names)}
        for joint, bone in overrides.items():
            if bone not in index:
                raise MotionFormatError(f"{source}: --map: {joint}: no bone {bone!r} in the skeleton")
            best.bones[_J[joint]] = index[bone]
    missing = [JOINT_NAMES[j] for j in REQUIRED if j not in best.bones]
    if missing:
        raise MotionFormatError(f"{source}: no bone found for SMPL's {', '.join(missing)} among the skeleton's "
                                f"{len(names)} bones ({', '.join(names[:12])}{' ...' if len(names) > 12 else ''}); "
                                "name them in a --map MAP.json ({\"left_hip\": \"BoneName\", ...})")
    if not all(j in best.bones for j in SPINE):
        top = best.bones.get(_J["neck"], best.bones.get(_J["head"]))
        best.spine_top = "neck" if _J["neck"] in best.bones or _J["head"] not in best.bones else "head"
        if top is None:  # no neck or head: the spine ends where the collars or shoulders meet
            shoulder = best.bones[_J["left_shoulder"]]
            top = parents[best.bones.get(_J["left_collar"], shoulder)]
        best.spine = _chain(parents, best.bones[0], top)
        if not best.spine:
            raise MotionFormatError(f"{source}: the neck or head bone {names[top]!r} is not below the pelvis bone "
                                    f"{names[best.bones[0]]!r}")
        for j in SPINE:
            best.bones.pop(j, None)
    return best


def load_map(path) -> dict:
    """A --map file: a JSON object {SMPL joint name: bone name}."""
    try:
        with open(path) as f:
            data = json.load(f)
    except OSError as e:
        raise MotionFormatError(f"--map {path}: cannot be read ({e.strerror})") from None
    except json.JSONDecodeError as e:
        raise MotionFormatError(f"--map {path}: not JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
        raise MotionFormatError(f"--map {path}: expected an object of SMPL joint names to bone names, "
                                f"found {type(data).__name__}")
    unknown = [k for k in data if k not in _J]
    if unknown:
        raise MotionFormatError(f"--map {path}: {unknown[0]!r} is not an SMPL joint name (expected one of "
                                f"{', '.join(JOINT_NAMES)})")
    return data


def spine_points(chain_positions: np.ndarray, top: str = "neck") -> np.ndarray:
    """SMPL's joints between the pelvis and `top` ("neck": spine1..3, (T, 3, 3); "head":
    spine1..3 and the neck, (T, 4, 3)) on a skeleton's spine chain (T, K, 3), pelvis first and
    `top` last: at the fractions of the chain's length where SMPL's own rest chain has them,
    measured along the polyline in every frame."""
    smpl = NEUTRAL_REST_JOINTS[[0, 3, 6, 9, 12, 15][: 5 if top == "neck" else 6]]
    steps = np.linalg.norm(np.diff(smpl, axis=0), axis=1)
    fractions = np.cumsum(steps)[:-1] / steps.sum()
    P = np.asarray(chain_positions, dtype=np.float64)
    T = np.arange(len(P))
    seg = np.linalg.norm(np.diff(P, axis=1), axis=-1)  # (T, K-1)
    cum = np.concatenate([np.zeros((len(P), 1)), np.cumsum(seg, 1)], 1)
    out = np.empty((len(P), len(fractions), 3))
    for k, f in enumerate(fractions):
        target = f * cum[:, -1]
        i = np.clip((cum[:, 1:] < target[:, None]).sum(1), 0, seg.shape[1] - 1)
        w = (target - cum[T, i]) / np.maximum(seg[T, i], 1e-12)
        out[:, k] = P[T, i] + w[:, None] * (P[T, i + 1] - P[T, i])
    return out
