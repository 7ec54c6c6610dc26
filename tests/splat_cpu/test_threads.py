import os
import subprocess
import sys


def _torch_threads_after(env_extra: dict) -> str:
    code = ("import sys; from splat_cpu import configure_threads; configure_threads(torch_threads=1); "
            "assert 'torch' not in sys.modules, 'configure_threads imported torch'; "
            "import torch; print(torch.get_num_threads())")
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"} | env_extra
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          check=True).stdout.split()[-1]


def test_torch_threads_are_set_without_importing_torch():
    """torch takes the count when it loads (the commands that never need torch do not pay
    for importing it), and a count the user put in the environment wins."""
    assert _torch_threads_after({}) == "1"
    assert _torch_threads_after({"OMP_NUM_THREADS": "2"}) == "2"
