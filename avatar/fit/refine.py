"""What a real capture gets a little wrong, learned with the avatar: the given poses, each
camera's colour, and masks that are off at the boundary or have holes and blobs.

- :class:`PoseCorrections`: per training frame, an axis-angle added to each of the 24 given
  joint rotations (the root's included) and a root translation, zero at the start and held to
  the given fit by a Gaussian prior (GauHuman, GART and 3DGS-Avatar refine SMPL poses as they
  fit, for the same reason), blurred over neighbouring frames (`SMOOTH`). The refined poses
  are saved with the avatar.
- :class:`CameraColours`: per camera a gain and a bias per channel, applied to the figure's
  part of the rendering (the bias scaled by its alpha, the background left as it is), kept neutral over
  the cameras (gains' geometric mean 1, biases' mean 0), so that the avatar's colours are what
  an average camera sees. Only with two cameras or more: with one, the avatar's colours and
  the camera's cannot be told apart. Off by default: on the real-capture protocol it measured
  0.1-0.3 dB worse with the given poses, and even (+0.02 to +0.04 dB) once they were refined;
  its clean copy lost 0.3 dB (the gains take up view-dependent light as well as the cameras'
  response).
- :class:`CameraPoses`: per camera a small rotation and translation of the world it sees
  (equivalently, of the camera), zero at the start and of mean zero over the cameras, since a
  motion of all cameras together is the subject's (the pose corrections' root). Applied to the
  view matrices, so that all views still go through one rasterizer call (its projection gives
  the view matrices' gradients). On by default with four cameras or more; with one, a
  camera's error and the pose's cannot be told apart.
- :func:`mask_weights`: how far to trust each pixel of a mask: a band of `BAND` pixels on both
  sides of its boundary counts `BAND_WEIGHT`; holes (background that a closing of the mask
  fills, or enclosed by it and smaller than HOLE_AREA of it) and pieces apart from the body (mask outside its largest connected region) count 0,
  in the mask loss and the colour loss alike, so that a hole does not carve the avatar and a
  blob does not grow it.
- :func:`background_plate` and :func:`resegment`: where a mask is unsure, the image says what
  is the subject. A static camera's background is the median of its frames where the masks
  leave it uncovered. Within `EVIDENCE` pixels of a mask's boundary (holes and blobs near it
  included), a pixel the mask holds is background where the camera's image matches that
  plate, and a pixel it leaves out is the subject where the image is clearly the subject's
  colour, not the plate's. Away from the boundary the mask stands, so a shadow or a change
  in the scene away from the subject changes nothing.
"""

from __future__ import annotations

import numpy as np
import torch

BAND, BAND_WEIGHT = 2, 0.25
EVIDENCE = 3  # pixels on each side of a mask's boundary where the image decides against the plate
CONTRAST = 0.1  # the subject's least difference from the plate for the image to tell them apart
COVER_SURE = 0.75  # the cover that makes a pixel the mask left out the subject's
PLATE_MATCH = 0.05  # a pixel the mask holds is background if it is this near the plate
# A plate pixel: the median of the frames whose mask is at least PLATE_MARGIN pixels away, known
# where PLATE_FRAMES frames or more saw it and their median absolute deviation is PLATE_SPREAD
# at most in every channel (a camera that moves, or a changing scene, leaves it unknown)
PLATE_MARGIN, PLATE_FRAMES, PLATE_SPREAD = 8, 3, 0.04
PLATE_SAMPLES = 30  # frames at most, spread over the capture, that a plate's median is taken over
HOLE_CLOSING = 9  # pixels: the closing that finds a mask's holes
HOLE_AREA = 0.02  # of the mask's area: enclosed background smaller than this is a hole
# The prior's scales: errors of this size cost 1 (before the loss weight)
POSE_SIGMA, TRANS_SIGMA = 0.05, 0.02  # radians (about 3 degrees), metres
# Adam's rates for the corrections at the start, falling exponentially to POSE_DECAY of them
# by the end: steady rates twice the old 3e-4 / 1e-4 bent exact poses (the hard protocol on its
# 0.3 dB limit), and the late steps are where a correction follows one frame's noise. Four
# times the old rates falling to 0.02: the real copy +0.8 dB, the hard protocol -0.02
# (benchmarks/RESULTS.md, 2026-12-20). They learn from the first iteration, blurred over
# frames (SMOOTH); without the blur, from the start at 10x the old rates, the clean capture
# lost 3.6 dB.
POSE_LR, SHIFT_LR, POSE_DECAY = 1.2e-3, 4e-4, 0.02
# The pose corrections' blur over neighbouring training frames (sigma, in frames): with the
# corrections from a fifth of the fit on, the real-capture protocol +0.5 dB, refined joints
# 2.13 -> 1.91 deg, and 0.17 dB back on the hard one; 4 frames measured a little better on
# both (+0.14, +0.04), 2 assumes less of the errors' smoothness (benchmarks/RESULTS.md,
# 2026-12-20)
SMOOTH = 2.0


class PoseCorrections(torch.nn.Module):
    """Per-frame corrections (module docstring) of F frames' given poses.

    The corrections are a Gaussian blur over neighbouring training frames (`SMOOTH` of them,
    in the order of `order`, e.g. the frames' numbers in the capture) of free per-frame
    parameters, so that an iteration's one frame teaches its neighbours too: a fit's pose
    errors drift over frames (an EasyMocap-style fit is smoothed over time), and each frame
    alone is seen in too few iterations to learn its own."""

    def __init__(self, frames: int, order=None):
        super().__init__()
        self.rotations = torch.nn.Parameter(torch.zeros(frames, 24, 3))
        self.shifts = torch.nn.Parameter(torch.zeros(frames, 3))
        rank = np.empty(frames)
        rank[np.argsort(np.arange(frames) if order is None else np.asarray(order), kind="stable")] = np.arange(frames)
        k = np.exp(-0.5 * ((rank[:, None] - rank[None]) / SMOOTH) ** 2) if SMOOTH > 0 else np.eye(frames)
        self.register_buffer("blur", torch.from_numpy(k / k.sum(1, keepdims=True)).float(), persistent=False)

    def _at(self, frame):
        """(rotations (..., 24, 3), shifts (..., 3)) of `frame` (an index or a slice)."""
        w = self.blur[frame]
        return (torch.tensordot(w, self.rotations, dims=([-1], [0])),
                torch.tensordot(w, self.shifts, dims=([-1], [0])))

    def apply(self, poses: torch.Tensor, trans: torch.Tensor, frame: int):
        """(poses (24, 3), trans (3,)) of `frame` corrected."""
        rotations, shifts = self._at(frame)
        return poses + rotations, trans + shifts

    def prior(self, frame: int) -> torch.Tensor:
        """The Gaussian prior of `frame`'s corrections: their mean square over the scales."""
        rotations, shifts = self._at(frame)
        return ((rotations / POSE_SIGMA) ** 2).mean() + ((shifts / TRANS_SIGMA) ** 2).mean()

    def refined(self, poses: np.ndarray, trans: np.ndarray):
        """All frames' given (poses (F, 24, 3), trans (F, 3)) corrected, numpy."""
        with torch.no_grad():
            rotations, shifts = self._at(slice(None))
            return poses + rotations.double().numpy(), trans + shifts.double().numpy()


class CameraColours(torch.nn.Module):
    """Per-camera gain and bias (module docstring) of C cameras."""

    def __init__(self, cameras: int):
        super().__init__()
        self.log_gains = torch.nn.Parameter(torch.zeros(cameras, 3))
        self.biases = torch.nn.Parameter(torch.zeros(cameras, 3))

    def apply(self, images: torch.Tensor, alpha: torch.Tensor, cams, background=None) -> torch.Tensor:
        """Renderings (V, H, W, 3) with alpha (V, H, W) over `background` (3,) (default black)
        as cameras `cams` (V,) see them: the figure's part (the rendering less its background)
        by the camera's gain, plus its bias times alpha; the background as it is."""
        gains = torch.exp(self.log_gains - self.log_gains.mean(0))[cams][:, None, None]
        biases = (self.biases - self.biases.mean(0))[cams][:, None, None]
        a = alpha[..., None]
        bg = 0.0 if background is None else torch.as_tensor(background, dtype=images.dtype) * (1 - a)
        return (images - bg) * gains + a * biases + bg


class CameraPoses(torch.nn.Module):
    """Per-camera corrections (module docstring) of C cameras."""

    def __init__(self, cameras: int):
        super().__init__()
        self.rotations = torch.nn.Parameter(torch.zeros(cameras, 3))
        self.shifts = torch.nn.Parameter(torch.zeros(cameras, 3))

    def apply(self, viewmats: torch.Tensor, cams) -> torch.Tensor:
        """World-to-camera matrices (V, 4, 4) of cameras `cams` (V,) corrected: each sees the
        world turned by R and moved by t, its matrix V·[R t; 0 1]."""
        from bridge.rotations import axis_angle_to_matrix

        R = axis_angle_to_matrix(self.rotations[cams] - self.rotations.mean(0))
        t = self.shifts[cams] - self.shifts.mean(0)
        bottom = viewmats.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(len(R), 1, 4)
        return viewmats @ torch.cat([torch.cat([R, t[..., None]], -1), bottom], 1)


def _disc(radius: int):
    import cv2

    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def mask_weights(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32 trust of each pixel of a bool mask (module docstring)."""
    import cv2

    m = mask.astype(np.uint8)
    if not m.any():
        return np.ones(mask.shape, np.float32)
    w = np.ones(mask.shape, np.float32)
    w[cv2.dilate(m, _disc(BAND)) != cv2.erode(m, _disc(BAND))] = BAND_WEIGHT
    closed = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (HOLE_CLOSING,) * 2))
    w[(m == 0) & (closed == 1)] = 0.0  # filled by the closing: a hole or a notch a few pixels wide
    count, labels, stats, _ = cv2.connectedComponentsWithStats(1 - m)  # background regions
    small = HOLE_AREA * int(m.sum())
    for k in range(1, count):  # enclosed and small: a hole (a hand on a hip leaves a large one)
        x, y, bw, bh, area = stats[k]
        if area < small and x > 0 and y > 0 and x + bw < m.shape[1] and y + bh < m.shape[0]:
            w[labels == k] = 0.0
    count, labels, stats, _ = cv2.connectedComponentsWithStats(m)
    if count > 2:  # pieces apart from the largest one
        largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        w[(labels > 0) & (labels != largest)] = 0.0
    return w


def background_plate(images: np.ndarray, masks: np.ndarray):
    """(plate (H, W, 3) float32, known (H, W) bool) of one static camera's frames: images
    (F, H, W, 3) as the camera saw them, masks (F, H, W) bool (module docstring; the plate
    is 0 where unknown, and outside the masks' box grown by EVIDENCE, where the evidence band
    never reaches). Medians are the lower one of an even count, over PLATE_SAMPLES frames at
    most (so that a long capture's plate costs what a short one's does)."""
    import cv2

    if len(images) > PLATE_SAMPLES:
        pick = np.linspace(0, len(images) - 1, PLATE_SAMPLES).round().astype(int)
        images, masks = images[pick], masks[pick]
    H, W = masks.shape[1:]
    plate, known = np.zeros((H, W, 3), np.float32), np.zeros((H, W), bool)
    ys, xs = np.nonzero(masks.any(0))
    if not len(xs):
        return plate, known
    box = (slice(max(ys.min() - EVIDENCE - 1, 0), ys.max() + EVIDENCE + 2),
           slice(max(xs.min() - EVIDENCE - 1, 0), xs.max() + EVIDENCE + 2))
    far = np.stack([cv2.dilate(m.astype(np.uint8), _disc(PLATE_MARGIN))[box] == 0 for m in masks])
    images = images[(slice(None), *box)]
    count = far.sum(0)
    middle = ((np.maximum(count, 1) - 1) // 2)[None, ..., None]

    def median(x):  # over the frames that saw each pixel: the others sort last as +inf
        v = np.where(far[..., None], x, np.float32(np.inf))
        v.sort(0)  # in place: np.sort's copy cost as much as the sort
        return np.take_along_axis(v, middle, 0)[0]

    middle_plate = median(images)
    known[box] = (count >= PLATE_FRAMES) & (median(np.abs(images - middle_plate)).max(-1) <= PLATE_SPREAD)
    plate[box] = np.where(known[box][..., None], middle_plate, 0.0)
    return plate, known


def evidence_band(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels within EVIDENCE of a bool mask's boundary, on either side."""
    import cv2

    m = mask.astype(np.uint8)
    return cv2.dilate(m, _disc(EVIDENCE)) != cv2.erode(m, _disc(EVIDENCE))


def resegment(image: np.ndarray, mask: np.ndarray, plate: np.ndarray, known: np.ndarray) -> np.ndarray:
    """(H, W) bool: `mask` with its evidence band decided by `image` (H, W, 3) as the camera
    saw it, against the camera's `plate` where it is `known` (module docstring). A pixel the
    mask holds is background where the image is within PLATE_MATCH of the plate in every
    channel. A pixel it leaves out is the subject where its cover is above COVER_SURE: how far
    its colour lies from the plate's towards the subject's nearest colour beyond the band (the
    projection of image − plate onto subject − plate), where that colour differs from the
    plate's by more than CONTRAST (nearer, the image cannot tell). The partly covered pixels
    of a right mask's edge are neither, and stay as they are.
    """
    import cv2

    edge = evidence_band(mask)
    band, inner = edge & known, mask & ~edge
    if not band.any() or not inner.any():
        return mask
    _, labels = cv2.distanceTransformWithLabels((~inner).astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(inner)  # each inner pixel's own label names it
    near = np.zeros(int(labels.max()) + 1, np.int64)
    near[labels[ys, xs]] = ys * mask.shape[1] + xs
    # only the band's pixels are decided: the colour tests run on them alone (a few per cent of
    # the image; over whole images they were most of a fit's start-up)
    by, bx = np.nonzero(band)
    seen, behind = image[by, bx], plate[by, bx]
    span = image.reshape(-1, 3)[near[labels[by, bx]]] - behind
    cover = ((seen - behind) * span).sum(-1) / np.maximum((span * span).sum(-1), 1e-12)
    out = mask.copy()
    held = mask[by, bx]
    out[by, bx] = np.where(held, np.abs(seen - behind).max(-1) > PLATE_MATCH,
                           (np.abs(span).max(-1) > CONTRAST) & (cover > COVER_SURE))
    return out
