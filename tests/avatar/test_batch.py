"""`motion2avatar batch`: planning and names, isolation of bad inputs, the manifest, resuming
after a kill, and the same jobs on a real (local, two-node) Ray cluster."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from avatar.batch import Job, Options, plan, run_batch
from avatar.cli import main
from bridge.skeleton import NEUTRAL_REST_JOINTS
from media import video_frames

SMALL = ["--size", "32", "--gaussians", "1000", "--fps", "10", "--floor", "none"]


def joints(path, frames=3, step=0.05):
    j = NEUTRAL_REST_JOINTS[None, :22] + np.linspace(0, step * frames, frames)[:, None, None] * [0, 0, 1]
    np.save(path, j)
    return path


def mdm(path, samples=2, reps=2, frames=4):
    motion = np.stack([np.asarray(np.load(joints(path.with_suffix(".tmp.npy"), frames)), np.float32)
                       .transpose(1, 2, 0) + 0.01 * k for k in range(samples * reps)])
    path.with_suffix(".tmp.npy").unlink()
    np.save(path, {"motion": motion, "text": ["a person walks"] * (samples * reps), "lengths": np.full(samples * reps, frames),
                   "num_samples": samples, "num_repetitions": reps}, allow_pickle=True)
    return path


def same_image(a, b):
    """Equal to within one 8-bit level (torch's float sums may round differently on other
    thread counts)."""
    import cv2

    x, y = cv2.imread(str(a)).astype(int), cv2.imread(str(b)).astype(int)
    return x.shape == y.shape and np.abs(x - y).max() <= 1


def manifest(out):
    return [json.loads(line) for line in (Path(out) / "manifest.jsonl").read_text().splitlines()]


def test_plan_names_outputs_from_inputs(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    joints(tmp_path / "a" / "walk.npy")
    joints(tmp_path / "b" / "walk.npy")
    mdm(tmp_path / "results.npy", samples=2, reps=3)
    np.save(tmp_path / "dance.pkl.npy", {"pred_position": np.zeros((3, 72))}, allow_pickle=True)
    jobs = plan([str(tmp_path / "a"), str(tmp_path / "b" / "*.npy"), str(tmp_path / "results.npy"),
                 str(tmp_path / "dance.pkl.npy"), str(tmp_path / "a" / "walk.npy")], tmp_path / "out")
    names = [Path(j.output).name for j in jobs]
    assert names[:2] == ["a_walk.mp4", "b_walk.mp4"]  # same stem: told apart by their folders
    assert names[2:8] == [f"results_s{s}_r{r}.mp4" for r in range(3) for s in range(2)]
    assert [(j.sample, j.repetition) for j in jobs[2:4]] == [(0, 0), (1, 0)]
    assert names[8:] == ["dance.mp4"]  # a file given twice is one job
    grid = plan([str(tmp_path / "results.npy")], tmp_path / "out", ext="folder", grid=True)
    assert grid == [Job(str(tmp_path / "results.npy"), str(tmp_path / "out" / "results"), grid=True)]
    for bad in ([str(tmp_path / "missing.npy")], [str(tmp_path / "*.bvh")]):
        assert main(["batch", *bad, "--out", str(tmp_path / "o")]) == 2


def test_bad_inputs_fail_their_own_jobs_and_reruns_skip_done_ones(tmp_path, capsys):
    ok1, ok2 = joints(tmp_path / "one.npy"), joints(tmp_path / "two.npy", frames=4)
    (tmp_path / "broken.npy").write_bytes(b"\x93NUMPY garbage")
    np.save(tmp_path / "shape.npy", np.zeros((3, 7)))
    mdm(tmp_path / "results.npy", samples=2, reps=1)
    out = tmp_path / "out"
    args = ["batch", str(tmp_path), "--out", str(out), "--workers", "1", *SMALL]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "broken.npy" in err and "shape.npy" in err and "Traceback" not in err
    records = {Path(r["output"]).name: r for r in manifest(out)}
    assert {n: r["status"] for n, r in records.items()} == {
        "broken.mp4": "failed", "one.mp4": "ok", "results_s0_r0.mp4": "ok", "results_s1_r0.mp4": "ok",
        "shape.mp4": "failed", "two.mp4": "ok"}
    assert records["two.mp4"]["frames"] == 2 and records["two.mp4"]["seconds"] > 0  # 4 frames at 20 fps -> 10 fps
    assert "(3, 7)" in records["shape.mp4"]["error"]
    assert sorted(p.name for p in out.iterdir()) == ["manifest.jsonl", "one.mp4", "results_s0_r0.mp4",
                                                      "results_s1_r0.mp4", "two.mp4"]
    before = {p.name: p.stat().st_mtime_ns for p in out.glob("*.mp4")}
    assert main(args) == 1  # the broken ones still fail; the rest are not redone
    second = manifest(out)[6:]
    assert sorted(r["status"] for r in second) == ["failed", "failed", "skipped", "skipped", "skipped", "skipped"]
    assert before == {p.name: p.stat().st_mtime_ns for p in out.glob("*.mp4")}
    assert ok1.exists() and ok2.exists()


def test_two_local_workers_render_the_same_as_one(tmp_path):
    for i in range(3):
        joints(tmp_path / f"m{i}.npy", frames=3 + i)
    opts = Options(size=32, gaussians=1000, fps=10.0, floor="none")
    jobs1 = plan([str(tmp_path)], tmp_path / "w1", ext=".png")
    jobs2 = plan([str(tmp_path)], tmp_path / "w2", ext=".png")
    assert run_batch(jobs1, opts, tmp_path / "w1", workers=1, progress=False) == []
    assert run_batch(jobs2, opts, tmp_path / "w2", workers=2, progress=False) == []
    pids = {r["worker"] for r in manifest(tmp_path / "w2")}
    assert len(pids) == 2 and f"pid {os.getpid()}" not in pids  # two pool processes did the work
    for j in jobs1:
        name = Path(j.output).name
        assert same_image(tmp_path / "w1" / name, tmp_path / "w2" / name)


def test_resume_after_sigkill_redoes_nothing_complete_and_leaves_no_partial_file(tmp_path):
    for i in range(6):
        joints(tmp_path / f"m{i}.npy", frames=40)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "avatar.cli", "batch", str(tmp_path / "*.npy"), "--out", str(out), "--workers", "1",
           "--size", "48", "--gaussians", "1000", "--fps", "20"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline:  # kill it once two jobs are in the manifest
            if (out / "manifest.jsonl").exists() and len(manifest(out)) >= 2:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    first = manifest(out)
    done_before = {r["output"] for r in first if r["status"] == "ok"}
    assert 2 <= len(done_before) < 6
    assert subprocess.run(cmd, capture_output=True).returncode == 0
    second = manifest(out)[len(first):]
    assert {r["output"] for r in second if r["status"] == "skipped"} == done_before
    assert len(second) == 6 and all(r["status"] in ("ok", "skipped") for r in second)
    assert sorted(p.name for p in out.iterdir()) == sorted(["manifest.jsonl"] + [f"m{i}.mp4" for i in range(6)])


def test_ray_runs_jobs_on_both_nodes_of_a_local_cluster(tmp_path):
    pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    for i in range(4):
        joints(tmp_path / f"m{i}.npy", frames=4)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        out = tmp_path / "out"
        jobs = plan([str(tmp_path)], out, ext=".png")
        assert run_batch(jobs, Options(size=32, gaussians=1000, fps=10.0, floor="none"), out, ray=cluster.address,
                         progress=False) == []
    finally:
        cluster.shutdown()
    records = manifest(out)
    assert [r["status"] for r in records] == ["ok"] * 4
    nodes = {r["worker"].split(" pid")[0] for r in records}
    assert len(nodes) == 2, nodes
    assert sorted(p.name for p in out.iterdir()) == ["m0.png", "m1.png", "m2.png", "m3.png", "manifest.jsonl"]
    # the same job function as the local pool: the same bytes
    local = tmp_path / "local"
    run_batch(plan([str(tmp_path / "m0.npy")], local, ext=".png"), Options(size=32, gaussians=1000, fps=10.0,
                                                                           floor="none"), local, workers=1,
              progress=False)
    assert same_image(local / "m0.png", out / "m0.png")


def test_ray_missing_is_a_clear_usage_error(tmp_path, capsys, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ray(name, *args, **kw):
        if name == "ray" or name.startswith("ray."):
            raise ImportError("No module named 'ray'")
        return real(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    joints(tmp_path / "m.npy")
    assert main(["batch", str(tmp_path / "m.npy"), "--out", str(tmp_path / "o"), "--ray", "auto", *SMALL]) == 2
    assert "pip install 'motion2avatar[ray]'" in capsys.readouterr().err


def _ctrl_c_as_usual():
    """In the child: Ctrl-C raises KeyboardInterrupt even where this test runs with SIGINT
    ignored (a background job of a non-interactive shell passes that on, and Python then
    installs no handler of its own)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_stops_the_pool_and_leaves_no_partial_outputs(tmp_path):
    """SIGINT to the whole process group, as a terminal's Ctrl-C sends it: the driver stops its
    workers, each removes the output it was writing, and the exit status is 130."""
    for i in range(6):
        joints(tmp_path / f"m{i}.npy", frames=60)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "avatar.cli", "batch", str(tmp_path / "*.npy"), "--out", str(out), "--workers", "2",
           "--size", "64", "--gaussians", "1000", "--fps", "20"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=_ctrl_c_as_usual)
    deadline = time.time() + 120
    while time.time() < deadline and not ((out / "manifest.jsonl").exists() and manifest(out)):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"Traceback" not in err, err.decode()
    names = [p.name for p in out.iterdir()]
    assert not [n for n in names if n.startswith(".")], names  # no temporaries
    recorded = {Path(r["output"]).name for r in manifest(out) if r["status"] == "ok"}
    videos = set(names) - {"manifest.jsonl"}
    assert recorded <= videos and len(videos) < 6  # stopped early
    for name in videos:  # whatever is there is complete: a re-run skips it rightly
        assert len(video_frames(out / name)) == 60
