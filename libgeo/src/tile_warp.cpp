#include "tile_warp.hpp"

#include <gdal_alg.h>
#include <gdal_priv.h>
#include <ogr_spatialref.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <map>
#include <memory>

#include "cvml/common/error.hpp"
#include "cvml/geo/gdal_support.hpp"

namespace cvml::geo::detail {

namespace {

// Adds a band of `type` over caller-owned memory to a MEM dataset.
void addMemBand(GDALDataset& ds, void* data, GDALDataType type, long long pixel_offset, long long line_offset) {
  char ptr[64] = {};
  CPLPrintPointer(ptr, data, sizeof(ptr) - 1);
  CPLStringList o;
  o.SetNameValue("DATAPOINTER", ptr);
  o.SetNameValue("PIXELOFFSET", std::to_string(pixel_offset).c_str());
  o.SetNameValue("LINEOFFSET", std::to_string(line_offset).c_str());
  if (ds.AddBand(type, o.List()) != CE_None) throwGdalError("stitch", "in-memory raster band");
}

struct DatasetCloser {
  void operator()(GDALDataset* ds) const {
    if (ds) GDALClose(ds);
  }
};
using DatasetPtr = std::unique_ptr<GDALDataset, DatasetCloser>;

// A MEM dataset over caller-owned pixel-interleaved samples (no copy): `bands` bands of `type`,
// `bands` samples per pixel.
DatasetPtr memDataset(int w, int h, void* data, GDALDataType type, int bands) {
  GDALDriver* mem = GetGDALDriverManager()->GetDriverByName("MEM");
  if (!mem) throw Error("stitch", "GDAL's MEM driver is unavailable");
  DatasetPtr ds(mem->Create("", w, h, 0, GDT_Byte, nullptr));
  if (!ds) throwGdalError("stitch", "in-memory raster");
  const long long sample = GDALGetDataTypeSizeBytes(type), stride = sample * bands;
  for (int b = 0; b < bands; ++b)
    addMemBand(*ds, static_cast<std::uint8_t*>(data) + b * sample, type, stride, stride * w);
  return ds;
}

void georeference(GDALDataset& ds, const GeoTransform& gt, const Crs& crs) {
  std::array<double, 6> g = gt.toGdal();
  ds.SetGeoTransform(g.data());
  ds.SetSpatialRef(&crs.ogr());
}

struct TransformerDeleter {
  void operator()(void* t) const {
    if (t) GDALDestroyTransformer(t);
  }
};
using TransformerPtr = std::unique_ptr<void, TransformerDeleter>;

}  // namespace

GDALResampleAlg resampleAlgorithm(const std::string& name) {
  static const std::map<std::string, GDALResampleAlg> algs = {{"near", GRA_NearestNeighbour},
                                                              {"bilinear", GRA_Bilinear},
                                                              {"cubic", GRA_Cubic},
                                                              {"cubicspline", GRA_CubicSpline},
                                                              {"lanczos", GRA_Lanczos},
                                                              {"average", GRA_Average},
                                                              {"rms", GRA_RMS},
                                                              {"mode", GRA_Mode},
                                                              {"max", GRA_Max},
                                                              {"min", GRA_Min},
                                                              {"med", GRA_Med},
                                                              {"q1", GRA_Q1},
                                                              {"q3", GRA_Q3},
                                                              {"sum", GRA_Sum}};
  const auto it = algs.find(name);
  if (it == algs.end())
    throw Error(
        "stitch",
        "--resample " + name +
            ": unknown (near, bilinear, cubic, cubicspline, lanczos, average, rms, mode, max, min, med, q1, q3, sum)");
  return it->second;
}

double kernelRadius(GDALResampleAlg alg) {
  switch (alg) {
    case GRA_NearestNeighbour:
      return 0.5;
    case GRA_Bilinear:
      return 1.0;
    case GRA_Cubic:
    case GRA_CubicSpline:
      return 2.0;
    case GRA_Lanczos:
      return 3.0;
    default:
      return 1.0;  // area methods: the destination pixel's footprint, at least one pixel
  }
}

WarpSuggestion suggestWarp(int w, int h, const GeoTransform& src_gt, const Crs& src, const Crs& dst) {
  initGdal();
  DatasetPtr ds = memDataset(w, h, nullptr, GDT_Byte, 0);
  georeference(*ds, src_gt, src);
  const std::string wkt = dst.wkt();
  CPLStringList opts;
  opts.SetNameValue("DST_SRS", wkt.c_str());
  clearGdalError();
  TransformerPtr t(GDALCreateGenImgProjTransformer2(ds.get(), nullptr, opts.List()));
  if (!t) throwGdalError("stitch", "no transformation from " + src.name() + " to " + dst.name());
  double gt[6], ext[4];
  int px = 0, lines = 0;
  if (GDALSuggestedWarpOutput2(ds.get(), GDALGenImgProjTransform, t.get(), gt, &px, &lines, ext, 0) != CE_None)
    throwGdalError("stitch", "cannot map the tile into " + dst.name());
  return {ext[0], ext[1], ext[2], ext[3], gt[1]};
}

void warpTile(const WarpSource& s, const GeoTransform& dst_gt, const Crs& dst, int W, int H, GDALResampleAlg alg,
              double error_px, double xscale, double yscale, const double* dst_nodata, Warped& result,
              std::vector<float>* edge_distance) {
  initGdal();
  // The warper only reads the source: the const_casts give GDAL's MEM driver its pointer type.
  DatasetPtr src = memDataset(s.w, s.h, const_cast<void*>(s.px), s.type, s.bands);
  int src_alpha = s.alpha_band;
  if (s.mask && !src_alpha) {
    addMemBand(*src, const_cast<std::uint8_t*>(s.mask), GDT_Byte, 1, s.w);
    src_alpha = s.bands + 1;
    src->GetRasterBand(src_alpha)->SetColorInterpretation(GCI_AlphaBand);
  } else if (src_alpha) {
    src->GetRasterBand(src_alpha)->SetColorInterpretation(GCI_AlphaBand);
  }
  georeference(*src, s.gt, *s.crs);
  const std::size_t n = static_cast<std::size_t>(W) * H;
  const std::size_t sample = GDALGetDataTypeSizeBytes(s.type);
  result.px.assign(n * s.bands * sample, 0);
  DatasetPtr out = memDataset(W, H, result.px.data(), s.type, s.bands);
  // Destination alpha: the source's own alpha band, or an extra Byte band (0..255), unless nodata.
  std::vector<std::uint8_t> extra_alpha;
  int dst_alpha = 0;
  if (!dst_nodata) {
    if (s.alpha_band) {
      dst_alpha = s.alpha_band;
    } else {
      extra_alpha.assign(n, 0);
      addMemBand(*out, extra_alpha.data(), GDT_Byte, 1, W);
      dst_alpha = s.bands + 1;
    }
    out->GetRasterBand(dst_alpha)->SetColorInterpretation(GCI_AlphaBand);
  }
  georeference(*out, dst_gt, dst);

  clearGdalError();
  TransformerPtr exact(GDALCreateGenImgProjTransformer2(src.get(), out.get(), nullptr));
  if (!exact) throwGdalError("stitch", "no transformation from " + s.crs->name() + " to " + dst.name());
  GDALTransformerFunc fn = GDALGenImgProjTransform;
  TransformerPtr approx;
  void* arg = exact.get();
  if (error_px > 0) {
    approx.reset(GDALCreateApproxTransformer(GDALGenImgProjTransform, exact.get(), error_px));
    fn = GDALApproxTransform;
    arg = approx.get();
  }

  GDALWarpOptions* wo = GDALCreateWarpOptions();
  struct Free {
    GDALWarpOptions* p;
    ~Free() { GDALDestroyWarpOptions(p); }
  } free_wo{wo};
  wo->hSrcDS = src.get();
  wo->hDstDS = out.get();
  // Every band but the alpha band (the warper writes that one as the coverage).
  std::vector<int> band_of;
  for (int b = 1; b <= s.bands; ++b)
    if (b != s.alpha_band) band_of.push_back(b);
  wo->nBandCount = static_cast<int>(band_of.size());
  wo->panSrcBands = static_cast<int*>(CPLMalloc(sizeof(int) * band_of.size()));
  wo->panDstBands = static_cast<int*>(CPLMalloc(sizeof(int) * band_of.size()));
  for (std::size_t k = 0; k < band_of.size(); ++k) wo->panSrcBands[k] = wo->panDstBands[k] = band_of[k];
  if (s.nodata) {
    wo->padfSrcNoDataReal = static_cast<double*>(CPLMalloc(sizeof(double) * band_of.size()));
    for (std::size_t k = 0; k < band_of.size(); ++k) wo->padfSrcNoDataReal[k] = s.nodata[band_of[k] - 1];
  }
  if (dst_nodata) {
    wo->padfDstNoDataReal = static_cast<double*>(CPLMalloc(sizeof(double) * band_of.size()));
    for (std::size_t k = 0; k < band_of.size(); ++k) wo->padfDstNoDataReal[k] = dst_nodata[band_of[k] - 1];
  }
  wo->nSrcAlphaBand = src_alpha;
  wo->nDstAlphaBand = dst_alpha;
  wo->eResampleAlg = alg;
  wo->pfnTransformer = fn;
  wo->pTransformerArg = arg;
  wo->papszWarpOptions = CSLSetNameValue(wo->papszWarpOptions, "INIT_DEST", dst_nodata ? "NO_DATA" : "0");
  if (xscale > 0 && yscale > 0) {
    char b[64];
    std::snprintf(b, sizeof b, "%.17g", xscale);
    wo->papszWarpOptions = CSLSetNameValue(wo->papszWarpOptions, "XSCALE", b);
    std::snprintf(b, sizeof b, "%.17g", yscale);
    wo->papszWarpOptions = CSLSetNameValue(wo->papszWarpOptions, "YSCALE", b);
  }
  GDALWarpResolveWorkingDataType(wo);
  GDALWarpOperation op;
  clearGdalError();
  if (op.Initialize(wo) != CE_None || op.ChunkAndWarpImage(0, 0, W, H) != CE_None)
    throwGdalError("stitch", "warping a tile into " + dst.name());
  result.density.clear();
  if (dst_alpha) {
    // The warper's alpha scale: 255 for Byte, 65535 for UInt16, 32767 for Int16 (DST_ALPHA_MAX).
    result.density.resize(n);
    if (!extra_alpha.empty()) {
      for (std::size_t k = 0; k < n; ++k) result.density[k] = extra_alpha[k] / 255.f;
    } else {
      const double amax = s.type == GDT_UInt16 ? 65535.0 : s.type == GDT_Int16 ? 32767.0 : 255.0;
      std::vector<double> a(n);
      if (out->GetRasterBand(dst_alpha)->RasterIO(GF_Read, 0, 0, W, H, a.data(), W, H, GDT_Float64, 0, 0, nullptr) !=
          CE_None)
        throwGdalError("stitch", "reading the warped alpha");
      for (std::size_t k = 0; k < n; ++k) result.density[k] = static_cast<float>(std::clamp(a[k] / amax, 0.0, 1.0));
    }
  }

  if (edge_distance) {
    edge_distance->assign(static_cast<std::size_t>(W) * H, -1.f);
    std::vector<double> x(W), y(W), z(W);
    std::vector<int> ok(W);
    for (int r = 0; r < H; ++r) {
      for (int c = 0; c < W; ++c) {
        x[c] = c + 0.5;
        y[c] = r + 0.5;
        z[c] = 0;
      }
      fn(arg, TRUE, W, x.data(), y.data(), z.data(), ok.data());
      float* row = edge_distance->data() + static_cast<std::size_t>(r) * W;
      for (int c = 0; c < W; ++c)
        if (ok[c]) {
          if (x[c] < 0 || y[c] < 0 || x[c] > s.w || y[c] > s.h) continue;  // outside the tile
          double dmin = 1e9;
          const double d4[4] = {x[c], y[c], s.w - x[c], s.h - y[c]};
          for (int e = 0; e < 4; ++e)
            if (s.seam_edges[e]) dmin = std::min(dmin, d4[e]);
          row[c] = static_cast<float>(dmin);
        }
    }
  }
}

}  // namespace cvml::geo::detail
