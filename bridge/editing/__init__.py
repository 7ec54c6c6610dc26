"""Changing motions: edits of one clip (:mod:`bridge.editing.edit`: trim, retime, mirror,
loop) and joining clips (:mod:`bridge.editing.join`)."""
