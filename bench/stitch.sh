#!/usr/bin/env bash
# bench/stitch: cvml-stitch vs GDAL (gdalbuildvrt + gdal_translate) on the same 64 tiles of
# 1280 x 1280 px (8 x 8, 40 px overlap, cut from a cvml-synth --size medium world: rendered
# imagery), same creation options (tiled 512, DEFLATE, PREDICTOR=2) and the same threads, in one
# run -- as DEFLATE GeoTIFF tiles and as the seed's format, PNG tiles with world files (no .prj:
# cvml-stitch gets --src-crs, GDAL's mosaic has no CRS).
# Prints both throughputs (output Mpx/s), both peak RSS and the ratios; then the same uncompressed
# (the pipelines apart from the codec they share).
# Goal (issue cvml-stitch): >= 1.6x GDAL's throughput at <= half its peak memory.
# Then registration: cvml's global solve vs the seed's serpentine chain on sigma = 3 px tiles.
#   bash bench/stitch.sh [WORKDIR] [THREADS]      (after bash setup.sh)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=${1:-out/bench-stitch}
threads=${2:-2}
bin=build/bin
mkdir -p "$work"
[ -f "$work/synth/manifest.json" ] || $bin/cvml-synth -o "$work/synth" --size medium --parts world --quiet --threads "$threads"
if [ ! -f "$work/tiles/t_7_7.tif" ]; then
  mkdir -p "$work/tiles"
  for i in $(seq 0 7); do for j in $(seq 0 7); do
    gdal_translate -q -co TILED=YES -co COMPRESS=DEFLATE -co PREDICTOR=2 -srcwin $((j * 1240)) $((i * 1240)) 1280 1280 \
      "$work/synth/world/satellite.tif" "$work/tiles/t_${i}_${j}.tif"
  done; done
fi
if [ ! -f "$work/png/t_7_7.png" ]; then
  mkdir -p "$work/png"
  for f in "$work"/tiles/t_*.tif; do
    b=$(basename "$f" .tif)
    gdal_translate -q -of PNG -co WORLDFILE=YES "$f" "$work/png/$b.png"
    rm -f "$work/png/$b.png.aux.xml"
  done
fi
/usr/bin/python3 - "$work" "$threads" "$bin" <<'PY'
import glob, json, os, subprocess, sys
work, threads, bin_ = sys.argv[1], sys.argv[2], sys.argv[3]
fmt = {"geotiff": ("tiles", sorted(glob.glob(work + "/tiles/t_*.tif")), []),
       "png+world file": ("png", sorted(glob.glob(work + "/png/t_*.png")), ["--src-crs", "EPSG:3857"])}
def measure(compress, extra=(), tile_format="geotiff"):
    folder, tiles, cvml_args = fmt[tile_format]
    """One cvml-stitch run and one GDAL run with the same creation options; returns the figures."""
    for f in ("gdal.vrt", "gdal.tif", "cvml.tif", "cvml.tif.json"):
        if os.path.exists(work + "/" + f):
            os.remove(work + "/" + f)
    co = ["-co", "TILED=YES", "-co", "BLOCKXSIZE=512", "-co", "BLOCKYSIZE=512", "-co", "COMPRESS=" + compress.upper(),
          "-co", "NUM_THREADS=" + threads] + (["-co", "PREDICTOR=2"] if compress != "none" else [])
    # Children's peak RSS is a running maximum: each side runs in its own fresh interpreter.
    side = lambda cmds: json.loads(subprocess.run([sys.executable, "-c", f"""
import resource, subprocess, time, os, json
env = dict(os.environ, GDAL_NUM_THREADS={threads!r})
t0 = time.perf_counter()
for c in {cmds!r}:
    subprocess.run(c, check=True, env=env)
print(json.dumps([time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss]))
"""], capture_output=True, text=True, check=True).stdout)
    t_cvml, rss_cvml = side([[bin_ + "/cvml-stitch", work + "/" + folder, "-o", work + "/cvml.tif", "--blend", "last",
                              "--compress", compress, "--threads", threads, "--quiet"] + cvml_args + list(extra)])
    t_gdal, rss_gdal = side([["gdalbuildvrt", "-q", work + "/gdal.vrt"] + tiles,
                             ["gdal_translate", "-q"] + co + [work + "/gdal.vrt", work + "/gdal.tif"]])
    g = json.load(open(work + "/cvml.tif.json"))["grid"]
    mpx = g["width"] * g["height"] / 1e6
    size = lambda f: round(os.path.getsize(work + "/" + f) / 1e6, 1)
    print(json.dumps({"what": "cvml-stitch " + " ".join(extra), "tiles": tile_format, "compress": compress, "threads": int(threads),
                      "seconds": round(t_cvml, 2), "mpx_per_s": round(mpx / t_cvml, 1), "peak_rss_mb": round(rss_cvml / 1024, 1),
                      "file_mb": size("cvml.tif")}))
    print(json.dumps({"what": "gdalbuildvrt + gdal_translate", "tiles": tile_format, "compress": compress, "threads": int(threads),
                      "seconds": round(t_gdal, 2), "mpx_per_s": round(mpx / t_gdal, 1), "peak_rss_mb": round(rss_gdal / 1024, 1),
                      "file_mb": size("gdal.tif")}))
    return t_gdal / t_cvml, rss_cvml / rss_gdal
ratio, rss_ratio = measure("deflate")
print(json.dumps({"throughput_ratio_vs_gdal": round(ratio, 2), "peak_rss_ratio_vs_gdal": round(rss_ratio, 2),
                  "goal": ">= 1.6x throughput at <= 0.5x peak RSS"}))
# cvml's DEFLATE is libdeflate level 6 (zlib 6's ratio); GDAL's default ZLEVEL=6 runs libdeflate at
# level 7 through libtiff (a ~2.5 % smaller file for twice the CPU). At GDAL's effort:
ratio7, _ = measure("deflate", ("--deflate-level", "7"))
print(json.dumps({"throughput_ratio_vs_gdal_at_equal_deflate_effort": round(ratio7, 2)}))
# Without compression: the two pipelines apart from the codec.
ratio0, _ = measure("none")
print(json.dumps({"throughput_ratio_vs_gdal_uncompressed": round(ratio0, 2)}))
# The seed's own tile format: PNG + world file (PNG's inflate, not DEFLATE-in-TIFF, is the decode).
ratio_p, rss_ratio_p = measure("deflate", tile_format="png+world file")
print(json.dumps({"png_throughput_ratio_vs_gdal": round(ratio_p, 2), "png_peak_rss_ratio_vs_gdal": round(rss_ratio_p, 2),
                  "goal": ">= 1.6x throughput at <= 0.5x peak RSS"}))
ratio_p0, _ = measure("none", tile_format="png+world file")
print(json.dumps({"png_throughput_ratio_vs_gdal_uncompressed": round(ratio_p0, 2)}))
PY
[ -f "$work/mis/tiles/utm-en/truth.csv" ] || $bin/cvml-synth -o "$work/mis" --parts tiles --schemes utm-en --misregister 3 \
  --quiet --threads "$threads"
$bin/cvml-bench-stitch-register "$work/mis/tiles/utm-en"
