#include "tile_warp.hpp"

#include <gdal_alg.h>
#include <gdal_priv.h>
#include <ogr_spatialref.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <memory>

#include "cvml/common/error.hpp"
#include "cvml/geo/gdal_support.hpp"

namespace cvml::geo::detail {

namespace {

struct DatasetCloser {
  void operator()(GDALDataset* ds) const {
    if (ds) GDALClose(ds);
  }
};
using DatasetPtr = std::unique_ptr<GDALDataset, DatasetCloser>;

// A MEM dataset over caller-owned interleaved bytes (no copy): `bands` bands of 1 byte each,
// `stride` bytes per pixel, w*stride bytes per row.
DatasetPtr memDataset(int w, int h, std::uint8_t* data, int bands, int stride) {
  GDALDriver* mem = GetGDALDriverManager()->GetDriverByName("MEM");
  if (!mem) throw Error("stitch", "GDAL's MEM driver is unavailable");
  DatasetPtr ds(mem->Create("", w, h, 0, GDT_Byte, nullptr));
  if (!ds) throwGdalError("stitch", "in-memory raster");
  for (int b = 0; b < bands; ++b) {
    char ptr[64] = {};
    CPLPrintPointer(ptr, data + b, sizeof(ptr) - 1);
    CPLStringList o;
    o.SetNameValue("DATAPOINTER", ptr);
    o.SetNameValue("PIXELOFFSET", std::to_string(stride).c_str());
    o.SetNameValue("LINEOFFSET", std::to_string(static_cast<long long>(stride) * w).c_str());
    if (ds->AddBand(GDT_Byte, o.List()) != CE_None) throwGdalError("stitch", "in-memory raster band");
  }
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
  static const std::map<std::string, GDALResampleAlg> algs = {
      {"near", GRA_NearestNeighbour}, {"bilinear", GRA_Bilinear}, {"cubic", GRA_Cubic}, {"cubicspline", GRA_CubicSpline},
      {"lanczos", GRA_Lanczos},       {"average", GRA_Average},   {"rms", GRA_RMS},     {"mode", GRA_Mode},
      {"max", GRA_Max},               {"min", GRA_Min},           {"med", GRA_Med},     {"q1", GRA_Q1},
      {"q3", GRA_Q3},                 {"sum", GRA_Sum}};
  const auto it = algs.find(name);
  if (it == algs.end())
    throw Error("stitch", "--resample " + name +
                              ": unknown (near, bilinear, cubic, cubicspline, lanczos, average, rms, mode, max, min, med, q1, q3, sum)");
  return it->second;
}

double kernelRadius(GDALResampleAlg alg) {
  switch (alg) {
    case GRA_NearestNeighbour: return 0.5;
    case GRA_Bilinear: return 1.0;
    case GRA_Cubic:
    case GRA_CubicSpline: return 2.0;
    case GRA_Lanczos: return 3.0;
    default: return 1.0;  // area methods: the destination pixel's footprint, at least one pixel
  }
}

WarpSuggestion suggestWarp(int w, int h, const GeoTransform& src_gt, const Crs& src, const Crs& dst) {
  initGdal();
  DatasetPtr ds = memDataset(w, h, nullptr, 0, 1);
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
              double error_px, std::vector<std::uint8_t>& rgba, std::vector<float>* edge_distance) {
  initGdal();
  // The warper only reads the source: the const_casts give GDAL's MEM driver its pointer type.
  DatasetPtr src = memDataset(s.w, s.h, const_cast<std::uint8_t*>(s.rgb), 3, 3);
  if (s.mask) {
    char ptr[64] = {};
    CPLPrintPointer(ptr, const_cast<std::uint8_t*>(s.mask), sizeof(ptr) - 1);
    CPLStringList o;
    o.SetNameValue("DATAPOINTER", ptr);
    if (src->AddBand(GDT_Byte, o.List()) != CE_None) throwGdalError("stitch", "in-memory alpha band");
    src->GetRasterBand(4)->SetColorInterpretation(GCI_AlphaBand);
  }
  georeference(*src, s.gt, *s.crs);
  rgba.assign(static_cast<std::size_t>(W) * H * 4, 0);
  DatasetPtr out = memDataset(W, H, rgba.data(), 4, 4);
  out->GetRasterBand(4)->SetColorInterpretation(GCI_AlphaBand);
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
  GDALWarpInitDefaultBandMapping(wo, 3);
  wo->nSrcAlphaBand = s.mask ? 4 : 0;
  wo->nDstAlphaBand = 4;
  wo->eResampleAlg = alg;
  wo->pfnTransformer = fn;
  wo->pTransformerArg = arg;
  wo->papszWarpOptions = CSLSetNameValue(wo->papszWarpOptions, "INIT_DEST", "0");
  GDALWarpResolveWorkingDataType(wo);
  GDALWarpOperation op;
  clearGdalError();
  if (op.Initialize(wo) != CE_None || op.ChunkAndWarpImage(0, 0, W, H) != CE_None)
    throwGdalError("stitch", "warping a tile into " + dst.name());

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
        if (ok[c]) row[c] = static_cast<float>(std::min({x[c], s.w - x[c], y[c], s.h - y[c]}));
    }
  }
}

}  // namespace cvml::geo::detail
