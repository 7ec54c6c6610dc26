"""Reading what the renderers write, for the tests."""

from __future__ import annotations


def video_frames(path) -> list:
    """Every frame of a video file, as OpenCV decodes it (BGR uint8)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            return frames
        frames.append(frame)
