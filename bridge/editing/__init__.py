"""Changing motions and judging them: edits of one clip (:mod:`bridge.editing.edit`: trim,
retime, mirror, loop), joining clips (:mod:`bridge.editing.join`), and the measures of a clip's
flaws (:mod:`bridge.editing.quality`)."""
