#!/usr/bin/env python3
"""The usual recipe for cut data, run as a peer of `mandoline generate`.

MuJoCo with a pre-split box: two boxes welded at the cut position, resting
on a fixed board; the weld is released at the "cut", the pieces settle for
2 s, and pre and post RGB-D frames are rendered (EGL on llvmpipe, no
shadows) at the camera and resolution of mandoline's data sets. Each worker
process keeps one model and one renderer and resets them per sample
(sizes, masses, poses, weld): the cheapest honest form of the recipe. One
cut per sample. Samples are written per worker as uint8 RGB and float16
depth (`.npy`, synced), like mandoline's shards.

It prints one JSON line: samples/s, and ms of CPU per sample for each
phase (reset, physics, render, write), summed over the workers.

    python3 benches/peer_mujoco.py --samples 512 --workers 2 --height 128 --width 256

Without MuJoCo it says how to install it into a local venv:

    python3 -m venv ../peer-venv && ../peer-venv/bin/pip install mujoco numpy
    ../peer-venv/bin/python benches/peer_mujoco.py
"""

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import tempfile
import time

# The board and camera of mandoline's scenes (src/scene/mod.rs defaults):
# board 0.382 x 0.24 m on a table at 0.774 m; camera 1.15 m back, 1.15 m
# above the floor, tilted down 0.27 rad, 0.45 rad horizontal field of view.
TABLE_TOP = 0.774
BOARD = (0.382, 0.24, 0.01)
CAM_DISTANCE, CAM_HEIGHT, CAM_TILT, FOV_X = 1.15, 1.15, 0.27, 0.45
TIMESTEP = 0.002
SETTLE_SECONDS = 2.0


def model_xml(height, width):
    board_top = TABLE_TOP + BOARD[2]
    s, c = math.sin(CAM_TILT), math.cos(CAM_TILT)
    fovy = math.degrees(2 * math.atan(math.tan(FOV_X / 2) * height / width))
    return f"""
<mujoco>
  <option timestep="{TIMESTEP}"/>
  <visual>
    <quality shadowsize="0"/>
    <global offwidth="{width}" offheight="{height}"/>
    <map znear="0.05" zfar="10"/>
  </visual>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" castshadow="false"/>
    <geom name="floor" type="plane" size="3 3 .1" rgba=".42 .42 .45 1"/>
    <geom name="table" type="box" pos="0 0 {TABLE_TOP / 2}" size=".6 .4 {TABLE_TOP / 2}" rgba=".55 .42 .30 1"/>
    <geom name="board" type="box" pos="0 0 {TABLE_TOP + BOARD[2] / 2}"
          size="{BOARD[0] / 2} {BOARD[1] / 2} {BOARD[2] / 2}" rgba=".86 .78 .62 1"/>
    <camera name="cam" pos="{-CAM_DISTANCE} 0 {CAM_HEIGHT}" xyaxes="0 -1 0 {s} 0 {c}" fovy="{fovy}"/>
    <body name="left" pos="-0.03 0 {board_top + 0.03}">
      <freejoint/>
      <geom name="left" type="box" size=".03 .02 .02" rgba=".3 .5 .2 1" friction=".6 .005 .0001"/>
    </body>
    <body name="right" pos="0.03 0 {board_top + 0.03}">
      <freejoint/>
      <geom name="right" type="box" size=".03 .02 .02" rgba=".3 .5 .2 1" friction=".6 .005 .0001"/>
    </body>
  </worldbody>
  <equality>
    <weld name="cut" body1="left" body2="right"/>
  </equality>
</mujoco>
"""


def warm(_):
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco  # noqa: F401
    import numpy  # noqa: F401


def worker(args):
    cpu_at_start = time.process_time()
    index, count, height, width, seed, out_dir = args
    import mujoco
    import numpy as np

    rng = np.random.default_rng(seed + index)
    model = mujoco.MjModel.from_xml_string(model_xml(height, width))
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height, width)
    depth_renderer = mujoco.Renderer(model, height, width)
    depth_renderer.enable_depth_rendering()
    cam = model.camera("cam").id
    left, right = model.body("left").id, model.body("right").id
    gl, gr = model.geom("left").id, model.geom("right").id
    density = 1000.0
    board_top = TABLE_TOP + BOARD[2]
    rgb = np.zeros((count, 2, height, width, 3), np.uint8)
    depth = np.zeros((count, 2, height, width), np.float16)
    phases = {"reset": 0.0, "physics": 0.0, "render": 0.0, "write": 0.0}

    def render(k, which):
        renderer.update_scene(data, camera=cam)
        rgb[k, which] = renderer.render()
        depth_renderer.update_scene(data, camera=cam)
        depth[k, which] = depth_renderer.render()

    for k in range(count):
        t = time.thread_time()
        length = rng.uniform(0.08, 0.2)
        cross = rng.uniform(0.2, 0.5) * length
        frac = rng.uniform(0.25, 0.75)
        yaw = rng.uniform(-math.pi, math.pi)
        cx, cy = rng.uniform(-0.08, 0.08), rng.uniform(-0.05, 0.05)
        mujoco.mj_resetData(model, data)
        halves = (frac * length, (1 - frac) * length)
        for body, geom, half, side in ((left, gl, halves[0], -1), (right, gr, halves[1], 1)):
            size = np.array([half / 2, cross / 2, cross * 0.4])
            model.geom_size[geom] = size
            mass = density * 8 * size.prod()
            model.body_mass[body] = mass
            model.body_inertia[body] = mass / 3 * np.array(
                [size[1] ** 2 + size[2] ** 2, size[0] ** 2 + size[2] ** 2, size[0] ** 2 + size[1] ** 2]
            )
            # Centre of this half along the box's long axis.
            along = -length / 2 + half / 2 if side < 0 else length / 2 - half / 2
            qadr = model.jnt_qposadr[model.body_jntadr[body]]
            data.qpos[qadr:qadr + 3] = (cx + along * math.cos(yaw), cy + along * math.sin(yaw), board_top + size[2])
            data.qpos[qadr + 3:qadr + 7] = (math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))
        data.eq_active[0] = 1
        mujoco.mj_setConst(model, data)
        mujoco.mj_forward(model, data)
        phases["reset"] += time.thread_time() - t

        t = time.thread_time()
        render(k, 0)
        phases["render"] += time.thread_time() - t

        t = time.thread_time()
        data.eq_active[0] = 0
        for _ in range(round(SETTLE_SECONDS / TIMESTEP)):
            mujoco.mj_step(model, data)
        phases["physics"] += time.thread_time() - t

        t = time.thread_time()
        render(k, 1)
        phases["render"] += time.thread_time() - t

    t = time.thread_time()
    for name, array in (("rgb", rgb), ("depth", depth)):
        path = os.path.join(out_dir, f"worker-{index}-{name}.npy")
        with open(path, "wb") as f:
            np.save(f, array)
            f.flush()
            os.fsync(f.fileno())
    phases["write"] += time.thread_time() - t
    return phases, time.process_time() - cpu_at_start


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=512)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--height", type=int, default=128)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--seed", type=int, default=2026)
    a = p.parse_args()
    try:
        import mujoco  # noqa: F401
    except ImportError:
        sys.exit(
            "peer_mujoco.py: no `mujoco` module; install it into a local venv:\n"
            "  python3 -m venv ../peer-venv && ../peer-venv/bin/pip install mujoco numpy\n"
            "  ../peer-venv/bin/python benches/peer_mujoco.py"
        )
    share = [a.samples // a.workers + (1 if i < a.samples % a.workers else 0) for i in range(a.workers)]
    with tempfile.TemporaryDirectory() as out:
        jobs = [(i, share[i], a.height, a.width, a.seed, out) for i in range(a.workers)]
        ctx = mp.get_context("spawn")
        with ctx.Pool(a.workers) as pool:
            # Start the workers (imports, EGL) before the clock, as
            # mandoline's renderers are made before its clock starts too.
            pool.map(warm, range(a.workers), chunksize=1)
            start = time.perf_counter()
            results = pool.map(worker, jobs)
            seconds = time.perf_counter() - start
    phases = {k: sum(r[0][k] for r in results) * 1e3 / a.samples for k in results[0][0]}
    process_cpu = sum(r[1] for r in results) * 1e3 / a.samples
    print(
        json.dumps(
            {
                "peer": "mujoco pre-split box",
                "mujoco": __import__("mujoco").__version__,
                "resolution": f"{a.height}x{a.width}",
                "workers": a.workers,
                "samples": a.samples,
                "seconds": round(seconds, 3),
                "samples_per_second": round(a.samples / seconds, 1),
                "cpu_ms_per_sample": {k: round(v, 3) for k, v in phases.items()},
                "process_cpu_ms_per_sample": round(process_cpu, 3),
                "lp_num_threads": os.environ.get("LP_NUM_THREADS", "default"),
            }
        )
    )


if __name__ == "__main__":
    main()
