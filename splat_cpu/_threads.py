"""Thread settings for a process that runs the rasterizer beside torch.

torch's CPU ops run on an OpenMP pool (libgomp) whose idle workers spin for a while before
sleeping. The rasterizer's own threads (`_warp.on_all_threads`) then compete with spinning
workers for the same cores, and with another busy process on the machine everything slows
many times over. Measured in benchmarks/load.py (numbers in benchmarks/RESULTS.md).
"""

from __future__ import annotations

import os
import sys
import warnings

# what configure_threads() sets unless told otherwise: chosen by benchmarks/load.py
WAIT_POLICY = "PASSIVE"


def configure_threads(wait_policy: str | None = WAIT_POLICY, torch_threads: int | None = None,
                      warp_threads: int | None = None) -> dict:
    """Set the thread settings of this process; returns what it set.

    - `wait_policy`: OpenMP's OMP_WAIT_POLICY ('PASSIVE': idle workers sleep at once, 'ACTIVE':
      they spin; None: leave it). OpenMP reads it when torch loads, so call this before the
      first `import torch`; afterwards only a warning says it came too late. A value already in
      the environment is kept: the user's choice wins.
    - `torch_threads`: torch.set_num_threads, or before torch loads OMP_NUM_THREADS, which it
      reads then (None: torch's default, one per core; a value already in the environment is
      kept).
    - `warp_threads`: the rasterizer's threads (None: SPLAT_CPU_THREADS, or one per core).

    Library callers that import torch themselves should call this first (or set
    OMP_WAIT_POLICY=PASSIVE in the environment); the motion2avatar CLI does it for its verbs.
    """
    done = {}
    if wait_policy is not None and "OMP_WAIT_POLICY" not in os.environ:
        if "torch" in sys.modules:
            warnings.warn("splat_cpu.configure_threads: torch is already imported, so OMP_WAIT_POLICY "
                          "cannot take effect in this process; call it before importing torch", stacklevel=2)
        else:
            os.environ["OMP_WAIT_POLICY"] = wait_policy
            done["OMP_WAIT_POLICY"] = wait_policy
    if torch_threads is not None:
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(int(torch_threads))
            done["torch_threads"] = int(torch_threads)
        elif "OMP_NUM_THREADS" not in os.environ:
            # torch takes its thread count from here when it loads; importing it now would
            # cost 2-3 s to the commands that never need it (view's meshes, convert)
            os.environ["OMP_NUM_THREADS"] = str(int(torch_threads))
            done["torch_threads"] = int(torch_threads)
    if warp_threads is not None:
        from . import _warp

        _warp.set_threads(int(warp_threads))
        done["warp_threads"] = int(warp_threads)
    return done
