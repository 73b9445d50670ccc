#!/usr/bin/python3
"""The peer for bench/sample.sh: what the seed code does per patch, with GDAL's Python bindings
and OpenCV (see patch() below).

    peer.py MAP PATCHES_CSV PROCESSES PATCH_SIZE
PATCHES_CSV: centre_x,centre_y,theta_deg per line (map pixels; rotation of the patch's up,
clockwise from map-up), the same patches cvml samples. Prints one JSON line. OpenCV runs single-
threaded in each process so that "1 process" means one core, as cvml's --threads 1.
"""
import json, math, sys, time
from multiprocessing import Pool

import cv2
from osgeo import gdal

MAP, CSV, PROCS, SIZE = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
cv2.setNumThreads(1)  # one core per process, like cvml's --threads
SRC = 800
_ds = None


def init():
    global _ds
    _ds = gdal.Open(MAP)


def patch(job):
    # The seed's readdata_Oxford.py: a (800 + 2 * 200)^2 crop around the patch centre, rotated
    # about its centre with getRotationMatrix2D + warpAffine to the full 1200 x 1200, the central
    # 800 x 800 cut out, then resized with INTER_AREA. Here the crop comes from the GeoTIFF
    # through GDAL instead of a PNG held in memory.
    cx, cy, theta = job
    r, c = int(round(cy)), int(round(cx))
    x0, y0, w, h = c - 600, r - 600, 1200, 1200
    x0c, y0c = max(0, x0), max(0, y0)
    x1c, y1c = min(_ds.RasterXSize, x0 + w), min(_ds.RasterYSize, y0 + h)
    win = _ds.ReadAsArray(x0c, y0c, x1c - x0c, y1c - y0c, band_list=[1, 2, 3]).transpose(1, 2, 0)
    if (x0c, y0c, x1c, y1c) != (x0, y0, x0 + w, y0 + h):
        win = cv2.copyMakeBorder(win, y0c - y0, y0 + h - y1c, x0c - x0, x0 + w - x1c, cv2.BORDER_CONSTANT)
    rot = cv2.getRotationMatrix2D((600, 600), theta, 1)
    img = cv2.warpAffine(win, rot, (1200, 1200))[200:1000, 200:1000, :]
    if SIZE != SRC:
        img = cv2.resize(img, (SIZE, SIZE), interpolation=cv2.INTER_AREA)
    return int(img[SIZE // 2, SIZE // 2, 0])


jobs = [tuple(float(v) for v in l.split(",")) for l in open(CSV) if l.strip()]
t0 = time.perf_counter()
if PROCS == 1:
    init()
    s = sum(patch(j) for j in jobs)
else:
    with Pool(PROCS, initializer=init) as pool:
        s = sum(pool.map(patch, jobs, chunksize=8))
dt = time.perf_counter() - t0
print(json.dumps({"what": "peer (GDAL Python + OpenCV warpAffine)", "processes": PROCS, "patches": len(jobs),
                  "patches_per_s": round(len(jobs) / dt, 2)}))
