#!/usr/bin/env python3
"""Trains the ultralytics peer (issue 17): YOLOv8n (or YOLO11n) from its yaml, from scratch,
one class, at image size 832 on the bundled model's training mosaics, with ultralytics' own
trainer and defaults, then exports it with ultralytics' own ONNX export.

    target/venv-ultralytics/bin/python tools/peer-ultralytics/train.py \
        --data target/train-data --out target/peer-ultralytics/run --minutes 40

The dataset is the one tools/train-detector/make_data.py renders: every
<split>/sceneNNNN/mosaic/images/*.png (1280x720, the 2x2 mosaic of four 640x360 frames) with
its YOLO label file in .../mosaic/labels/ (ultralytics finds it by the images -> labels
path rule). Train = every train scene on disk but the validation ones (--val-scene-ids, the
bundled model's model-selection scenes), val = those, test = the held-out plaza scenes
(never read in training). The lists and the dataset yaml are written under --out.
ultralytics letterboxes each 1280x720 mosaic to 832x468 in 832x832, as skyweave-detector
does.

Device: CUDA when torch sees a GPU (device 0), else the CPU (--device to force one).
--minutes bounds the training by wall time (ultralytics' `time`, which sets the epoch count
and learning-rate schedule after the first epoch); without it, --epochs (the GPU run: to
convergence). The weights stay under --out: they are never bundled.
"""
import argparse
import os
import sys
import time
from pathlib import Path


def parse_ids(text: str) -> set:
    ids = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        lo, _, hi = part.partition("-")
        ids.update(range(int(lo), int(hi or lo) + 1))
    return ids


def mosaics(root: Path, split: str, keep=lambda scene_id: True) -> list:
    out = []
    for scene in sorted((root / split).glob("scene*")):
        try:
            sid = int(scene.name[len("scene"):])
        except ValueError:
            continue
        if keep(sid):
            out += sorted(str(p.resolve()) for p in (scene / "mosaic" / "images").glob("*.png"))
    return out


def write_dataset(data: Path, out: Path, val_ids: set) -> Path:
    """Image lists and the dataset yaml ultralytics reads; returns the yaml's path."""
    if not (data / "train").is_dir():
        sys.exit(f"error: {data}/train does not exist: render it with tools/train-detector/make_data.py "
                 "(models/README.md, Regenerate)")
    lists = {
        "train": mosaics(data, "train", lambda s: s not in val_ids),
        "val": mosaics(data, "train", lambda s: s in val_ids),
        "test": mosaics(data, "test"),
    }
    for split, files in lists.items():
        if not files:
            sys.exit(f"error: no {split} mosaics under {data} (val scenes {sorted(val_ids)[:3]}...): "
                     "render them with tools/train-detector/make_data.py")
        (out / f"{split}.txt").write_text("\n".join(files) + "\n")
    y = out / "dataset.yaml"
    y.write_text(
        f"path: {out.resolve()}\ntrain: train.txt\nval: val.txt\ntest: test.txt\nnames:\n  0: person\n")
    print(f"dataset: {len(lists['train'])} train, {len(lists['val'])} val, {len(lists['test'])} test mosaics",
          flush=True)
    return y


def model_yaml(arch: str, out: Path) -> Path:
    """The packaged yaml of `arch` (yolov8n, yolo11n, ...) with nc = 1, named so ultralytics
    reads the scale from the name."""
    import ultralytics
    import yaml

    family = {"yolov8": "v8/yolov8.yaml", "yolo11": "11/yolo11.yaml"}
    base = next((f for k, f in family.items() if arch.startswith(k)), None)
    if base is None or len(arch) != len(arch.rstrip("nsmlx")) + 1:
        sys.exit(f"error: --model {arch}: expected yolov8n/s/m/l/x or yolo11n/s/m/l/x")
    cfg = yaml.safe_load((Path(ultralytics.__file__).parent / "cfg/models" / base).read_text())
    cfg["nc"] = 1
    p = out / f"{arch}.yaml"
    p.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return p


def pick_device(want: str) -> str:
    import torch

    if want != "auto":
        return want
    return "0" if torch.cuda.is_available() else "cpu"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="target/train-data")
    ap.add_argument("--out", default="target/peer-ultralytics/run")
    ap.add_argument("--model", default="yolov8n", help="yolov8n (default) or yolo11n, ...")
    ap.add_argument("--imgsz", type=int, default=832)
    ap.add_argument("--minutes", type=float, default=None, help="wall-time budget of the training")
    ap.add_argument("--epochs", type=int, default=300, help="without --minutes (ultralytics' own default: 100)")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2,
                    help="torch CPU threads (ultralytics' own choice is cores - 1: 1 on two cores; "
                         "the bundled model trained with 2)")
    ap.add_argument("--device", default="auto", help="auto: CUDA device 0 when present, else cpu")
    ap.add_argument("--val-scene-ids", default="994-999,1594-1599,1994-1999")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_CONFIG_DIR", str((out / "ultralytics-config").resolve()))
    data_yaml = write_dataset(Path(a.data), out, parse_ids(a.val_scene_ids))

    import ultralytics.utils.torch_utils as tu
    from ultralytics import YOLO

    device = pick_device(a.device)
    if device == "cpu":
        tu.NUM_THREADS = a.threads  # select_device sets torch's threads to it for CPU training
    print(f"device: {device} (torch sees CUDA: {device != 'cpu'})", flush=True)
    model = YOLO(str(model_yaml(a.model, out)))
    t0 = time.time()
    kw = dict(time=a.minutes / 60.0) if a.minutes else dict(epochs=a.epochs)
    model.train(data=str(data_yaml), imgsz=a.imgsz, batch=a.batch, workers=a.workers, device=device,
                project=str(out.resolve()), name="train", exist_ok=True, seed=a.seed, plots=False,
                pretrained=False, amp=device != "cpu", **kw)
    print(f"trained in {(time.time() - t0) / 60:.1f} min", flush=True)
    best = out / "train" / "weights" / "best.pt"
    onnx = YOLO(str(best)).export(format="onnx", imgsz=a.imgsz)
    print(f"exported {onnx}", flush=True)


if __name__ == "__main__":
    main()
