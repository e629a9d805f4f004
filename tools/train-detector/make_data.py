#!/usr/bin/env python3
"""Generates the detector's training and held-out test data with skyweave-ingest.

Writes one random four-drone deployment config per scene into a temp dir and calls
`skyweave-ingest --config CFG --export-dataset OUT/<split>/<scene> --steps S --every K`.
Training scenes use ground park or field, then (--randomized-scenes) the domain-randomised
ground, then (--wooded-scenes) scenes dense with trees seen obliquely; the held-out test
scenes use ground plaza (never seen in training) and a disjoint seed range. Per scene: sim seed, actor count, walking
pattern and speed (actor looks are drawn from the seed), trees, sun elevation / azimuth,
brightness; per drone: altitude 8-30 m, off-nadir 0-60 degrees, hfov 75-100 degrees, a
hover or orbit path aimed at the walking area.

    python3 tools/train-detector/make_data.py --out target/train-data \
        --train-scenes 400 --test-scenes 60 --jobs 2

Or, with --from-configs DIR, training scenes from deployment files written by the scenario
suite's generator (`skyweave-eval suite tools/train-detector/train-suite.toml
--write-configs DIR`: 1-6 drones in the suite's formations, 640x360 or 1280x720 cameras),
exported in the detector's grid layout (`skyweave-ingest --layout grid`, into each scene's
grid/), numbered from --first-scene:

    python3 tools/train-detector/make_data.py --from-configs target/train-suite-configs \
        --first-scene 600 --scenes 300 --out target/train-steep
"""
import argparse
import math
import os
import random
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def scene_toml(rng: random.Random, seed: int, ground: str, kind: str = "plain") -> str:
    """One scene: `plain`, `wooded` (dense trees seen obliquely) or `steep` (the scenario
    suite's distributions widened: drones 6-45 m up, 25-75 degrees off nadir, 2-30 people
    of every movement, 0-25 trees)."""
    wooded, steep = kind == "wooded", kind == "steep"
    hx = rng.uniform(12.0, 30.0)
    hy = rng.uniform(12.0, 30.0)
    actors = rng.randint(2, 30) if steep else rng.randint(4, 24)
    patterns = ["random_walk", "random_walk", "straight_line", "cross_path", "static"]
    if steep:
        patterns += ["groups", "groups", "stop_and_go", "stop_and_go"]
    pattern = rng.choice(patterns)
    v0 = rng.uniform(0.5, 1.2)
    lines = [
        "[fabric]", "rate_hz = 30.0", "",
        "[camera]", "width = 640", "height = 360", "hfov_deg = 90.0",
        "off_nadir_deg = 45.0", 'mount = "gimbal"', "",
        "[ingest]", 'source = "sim"', "",
        "[sim]",
        f"seed = {seed}",
        f"half_extent = [{hx:.2f}, {hy:.2f}]",
        f"actors = {actors}",
        f'pattern = "{pattern}"',
        f"actor_speed = [{v0:.2f}, {v0 + rng.uniform(0.2, 1.0):.2f}]",
        f"trees = {rng.randint(30, 80) if wooded else rng.randint(0, 25)}",
        f'ground = "{ground}"',
        f"sun_elevation_deg = {rng.uniform(20.0, 85.0):.1f}",
        f"sun_azimuth_deg = {rng.uniform(0.0, 360.0):.1f}",
        f"brightness = {rng.uniform(0.55, 1.3):.2f}",
        "",
    ]
    for d in range(4):
        z = rng.uniform(6.0, 45.0) if steep else rng.uniform(8.0, 30.0)
        th = rng.uniform(25.0, 75.0) if steep else rng.uniform(30.0 if wooded else 0.0, 60.0)
        hfov = rng.uniform(75.0, 100.0)
        # the point the optical axis meets the ground: somewhere in the walking area
        lx, ly = rng.uniform(-0.6, 0.6) * hx, rng.uniform(-0.6, 0.6) * hy
        yaw = rng.uniform(-math.pi, math.pi)
        reach = z * math.tan(math.radians(th))
        x, y = lx - reach * math.cos(yaw), ly - reach * math.sin(yaw)
        lines += [
            "[[drone]]", f"id = {d}",
            f"start = [{x:.2f}, {y:.2f}, {z:.2f}]",
            f"yaw_deg = {math.degrees(yaw):.2f}",
        ]
        if rng.random() < 0.3:
            r = max(3.0, math.hypot(x, y))
            lines.append(
                f"path = {{ kind = \"orbit\", center = [0.0, 0.0], radius = {r:.2f}, "
                f"speed = {rng.uniform(0.5, 2.5):.2f}, clockwise = {str(rng.random() < 0.5).lower()}, "
                f"look_at_center = {str(th > 10.0).lower()} }}"
            )
        lines += [
            "[drone.camera]", "width = 640", "height = 360",
            f"hfov_deg = {hfov:.1f}", f"off_nadir_deg = {th:.2f}", 'mount = "gimbal"', "",
        ]
    return "\n".join(lines) + "\n"


def parse_scene_ranges(text: str) -> list:
    """'0-599,994-999,1200' -> the scene numbers it names (train.py's --val-scene-ids too)."""
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += range(int(lo), int(hi or lo) + 1)
    return out


def export(a, cfg: str, out: str, layout: str) -> int:
    """One scene: skyweave-ingest --export-dataset; skipped when it is already on disk."""
    if os.path.exists(os.path.join(out, layout, "annotations.json")):
        return 0
    p = subprocess.run(
        [a.ingest, "--config", cfg, "--export-dataset", out, "--layout", layout,
         "--steps", str(a.steps), "--every", str(a.every)],
        capture_output=True, text=True)
    if p.returncode != 0:
        print(f"{out}: exit {p.returncode}: {p.stderr.strip()[-400:]}", file=sys.stderr)
    return p.returncode


def from_configs(a) -> int:
    names = sorted((n for n in os.listdir(a.from_configs) if n.endswith(".toml")), key=lambda n: (len(n), n))
    if a.scenes is not None:
        names = names[:a.scenes]
    if not names:
        print(f"error: --from-configs {a.from_configs}: no .toml files", file=sys.stderr)
        return 2
    jobs = [(os.path.join(a.from_configs, n), os.path.join(a.out, "train", f"scene{a.first_scene + k:04d}"))
            for k, n in enumerate(names)]
    def run(job):
        rc = export(a, job[0], job[1], "grid")
        if rc == 0 and a.drop_single:
            shutil.rmtree(os.path.join(job[1], "single"), ignore_errors=True)
        return rc

    with ThreadPoolExecutor(a.jobs) as ex:
        rcs = list(ex.map(run, jobs))
    bad = sum(1 for r in rcs if r != 0)
    print(f"{len(jobs) - bad}/{len(jobs)} scenes written under {a.out}/train "
          f"(scenes {a.first_scene}-{a.first_scene + len(jobs) - 1}, grid layout)")
    return 1 if bad else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join(ROOT, "target/train-data"))
    ap.add_argument("--ingest", default=os.path.join(ROOT, "target/release/skyweave-ingest"))
    ap.add_argument("--train-scenes", type=int, default=400)
    ap.add_argument("--randomized-scenes", type=int, default=0,
                    help="training scenes on the domain-randomised ground, after the park/field ones "
                         "(scene numbers and sim seeds continue theirs)")
    ap.add_argument("--wooded-scenes", type=int, default=0,
                    help="training scenes with 30-80 trees seen at 30-60 degrees off nadir (oblique "
                         "trunks look like people), after the randomised ones; ground park, field or "
                         "randomised")
    ap.add_argument("--steep-scenes", type=int, default=0,
                    help="more training scenes, numbered after the wooded ones, drawn from the scenario "
                         "suite's distributions widened (6-45 m up, 25-75 degrees off nadir, groups and "
                         "stop-and-go walkers; ground park, field or randomised)")
    ap.add_argument("--test-scenes", type=int, default=60)
    ap.add_argument("--from-configs", default=None,
                    help="export the deployment files of DIR (sorted by name; a suite's --write-configs) "
                         "as training scenes in the grid layout instead of drawing scenes here")
    ap.add_argument("--first-scene", type=int, default=0, help="with --from-configs: the first scene number")
    ap.add_argument("--scenes", type=int, default=None, help="with --from-configs: export only the first N")
    ap.add_argument("--drop-single", action="store_true",
                    help="with --from-configs: remove each scene's single/ (the per-drone frames) once "
                         "exported; training reads only grid/ (a 1280x720 scene is about 25 MB with them)")
    ap.add_argument("--train-subset", default=None,
                    help="render only these training scene numbers, e.g. 0-599,994-999 (each keeps the "
                         "seed, ground and layout it has in the full set; test scenes are all rendered)")
    ap.add_argument("--steps", type=int, default=120, help="sim steps per scene (30 Hz)")
    ap.add_argument("--every", type=int, default=30, help="keep every n-th step")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2026, help="generator seed")
    a = ap.parse_args()

    if a.from_configs:
        return from_configs(a)
    rng = random.Random(a.seed)
    jobs = []
    for i in range(a.train_scenes):
        jobs.append(("train", i, 100_000 + i, rng.choice(["park", "field"]), "plain"))
    for k in range(a.randomized_scenes):
        i = a.train_scenes + k
        jobs.append(("train", i, 100_000 + i, "randomized", "plain"))
    for k in range(a.wooded_scenes):
        i = a.train_scenes + a.randomized_scenes + k
        jobs.append(("train", i, 100_000 + i, rng.choice(["park", "field", "randomized"]), "wooded"))
    for k in range(a.steep_scenes):
        i = a.train_scenes + a.randomized_scenes + a.wooded_scenes + k
        jobs.append(("train", i, 100_000 + i, rng.choice(["park", "field", "randomized"]), "steep"))
    for i in range(a.test_scenes):
        jobs.append(("test", i, 900_000 + i, "plaza", "plain"))
    if a.train_subset:
        keep = set(parse_scene_ranges(a.train_subset))
        jobs = [j for j in jobs if j[0] != "train" or j[1] in keep]
    tmp = tempfile.mkdtemp(prefix="skyweave-train-cfg-")

    def run(job):
        split, i, seed, ground, kind = job
        out = os.path.join(a.out, split, f"scene{i:04d}")
        cfg = os.path.join(tmp, f"{split}{i:04d}.toml")
        with open(cfg, "w") as f:
            f.write(scene_toml(random.Random(seed), seed, ground, kind))
        return export(a, cfg, out, "mosaic")

    with ThreadPoolExecutor(a.jobs) as ex:
        rcs = list(ex.map(run, jobs))
    bad = sum(1 for r in rcs if r != 0)
    print(f"{len(jobs) - bad}/{len(jobs)} scenes written under {a.out} (configs in {tmp})")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
