#!/usr/bin/python3
"""The peer for bench/loader.sh: a PyTorch DataLoader (Debian's python3-torch) doing per sample
what cvml's loader does, with OpenCV and GDAL, the way a PyTorch port of the seed would:

  robotcar: ground PNG -> cv2.imread -> INTER_AREA to 231 x 154; satellite patch: the mosaic read
            once with GDAL in the parent (shared with the forked workers copy-on-write), rotated
            and cut with cv2.warpAffine to 800 x 800 about the patch centre, INTER_AREA to 512
            (the seed's rotate-then-resize); both ImageNet-normalised to float CHW; the Gaussian
            target (sigma 4 px) with NumPy.
  vigor:    panorama JPEG -> INTER_AREA to 640 x 320, circular shift by U(-10, 10) deg; a random
            one of the 4 satellite images -> INTER_AREA to 512; normalisation and target as above.
batch 8, num_workers = W, persistent workers, OpenCV single-threaded in each worker.

    peer.py robotcar ROOT MAP PATCHES_CSV WORKERS BATCHES
    peer.py vigor ROOT SPLIT - WORKERS BATCHES
PATCHES_CSV (robotcar): ground,m00,m01,m02,m10,m11,m12,cam_x,cam_y per line -- patch_from_map at
512 px of cvml-sample's train-mode manifest, so both sides cut the same patches.
"""
import json, math, os, random, sys, time

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

KIND, ROOT, SRC, CSV, WORKERS, BATCHES = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]), int(sys.argv[6])
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)
torch.set_num_threads(1)


def normalise(rgb):
    return torch.from_numpy(((rgb.astype(np.float32) / 255.0 - MEAN) / STD).transpose(2, 0, 1).copy())


def target(size, x, y, sigma):
    c = np.arange(size, dtype=np.float64) + 0.5
    gx, gy = np.exp(-0.5 * ((c - x) / sigma) ** 2), np.exp(-0.5 * ((c - y) / sigma) ** 2)
    t = np.outer(gy, gx)
    return torch.from_numpy((t / t.sum()).astype(np.float32))


def worker_init(_):
    cv2.setNumThreads(1)


class RobotCar(Dataset):
    def __init__(self):
        from osgeo import gdal
        ds = gdal.Open(SRC)
        self.map = np.ascontiguousarray(ds.ReadAsArray(band_list=[1, 2, 3]).transpose(1, 2, 0))
        self.rows = [l.rstrip("\n").split(",") for l in open(CSV) if l.strip()]

    def __len__(self):
        return len(self.rows)

    def __getitem__(self, i):
        r = self.rows[i]
        g = cv2.cvtColor(cv2.imread(os.path.join(ROOT, r[0])), cv2.COLOR_BGR2RGB)
        g = cv2.resize(g, (231, 154), interpolation=cv2.INTER_AREA)
        m = np.array([float(v) for v in r[1:7]]).reshape(2, 3)
        m800 = m * (800 / 512)  # patch_from_map at 800 px, then INTER_AREA to 512 (the seed's order)
        sat = cv2.warpAffine(self.map, m800, (800, 800), flags=cv2.INTER_LINEAR)
        sat = cv2.resize(sat, (512, 512), interpolation=cv2.INTER_AREA)
        return {"ground": normalise(g), "satellite": normalise(sat),
                "target": target(512, float(r[7]), float(r[8]), 4.0), "index": i}


class Vigor(Dataset):
    def __init__(self):
        self.lines = [l.split() for l in open(SRC) if l.strip()]
        self.city = os.path.join(ROOT, "NewYork")

    def __len__(self):
        return len(self.lines)

    def __getitem__(self, i):
        f = self.lines[i]
        rng = random.Random(i)
        pano = cv2.cvtColor(cv2.imread(os.path.join(self.city, "panorama", f[0])), cv2.COLOR_BGR2RGB)
        pano = cv2.resize(pano, (640, 320), interpolation=cv2.INTER_AREA)
        pano = np.roll(pano, int(round(rng.uniform(-10, 10) / 360 * 640)), axis=1)
        k = rng.randrange(4)
        sat = cv2.cvtColor(cv2.imread(os.path.join(self.city, "satellite", f[1 + 3 * k])), cv2.COLOR_BGR2RGB)
        sat = cv2.resize(sat, (512, 512), interpolation=cv2.INTER_AREA)
        r, c = float(f[2 + 3 * k]), float(f[3 + 3 * k])
        s = 512 / 640
        return {"ground": normalise(pano), "satellite": normalise(sat),
                "target": target(512, (320 - c) * s, (320 + r) * s, 4.0), "index": i}


ds = RobotCar() if KIND == "robotcar" else Vigor()
t_start = time.perf_counter()
dl = DataLoader(ds, batch_size=8, shuffle=True, drop_last=True, num_workers=WORKERS,
                persistent_workers=WORKERS > 0, worker_init_fn=worker_init if WORKERS else None)
got, t0 = 0, None
while got < BATCHES + 1:
    for b in dl:
        if got == 0:
            t0 = time.perf_counter()
        got += 1
        if got >= BATCHES + 1:
            break
secs = time.perf_counter() - t0


def pss_mb():  # the parent and its workers: proportional set size (shared pages divided)
    total = 0.0
    try:
        kids = open(f"/proc/{os.getpid()}/task/{os.getpid()}/children").read().split()
    except OSError:
        kids = []
    for pid in [os.getpid()] + [int(k) for k in kids]:
        try:
            for line in open(f"/proc/{pid}/smaps_rollup"):
                if line.startswith("Pss:"):
                    total += float(line.split()[1]) / 1024
        except OSError:
            pass
    return total


print(json.dumps({"side": "pytorch", "dataset": KIND, "workers": WORKERS, "batch": 8, "batches": BATCHES,
                  "samples_per_s": round(BATCHES * 8 / secs, 2), "startup_s": round(t0 - t_start, 2),
                  "pss_sum_mb": round(pss_mb(), 1)}))
