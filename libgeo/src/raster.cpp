#include "cvml/geo/raster.hpp"

#include <gdal_priv.h>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/geo/gdal_support.hpp"

namespace cvml::geo {

struct GeoTiffWriter::Impl {
  std::string component;
  AtomicOutput out;
  GDALDataset* ds = nullptr;
  Impl(const std::filesystem::path& p, bool overwrite, const std::string& c)
      : component(c), out(p, overwrite, c) {}
  ~Impl() {
    if (ds) GDALClose(ds);
  }
};

GeoTiffWriter::GeoTiffWriter(const std::filesystem::path& path, int width, int height, int bands,
                             const GeoTransform& world_from_pixel, const Crs& crs,
                             const GeoTiffOptions& o, bool overwrite, const std::string& component)
    : impl_(std::make_unique<Impl>(path, overwrite, component)),
      width_(width),
      height_(height),
      bands_(bands) {
  initGdal();
  if (width <= 0 || height <= 0 || (bands != 1 && bands != 3 && bands != 4))
    throw Error(component, "output " + path.string() + ": bad raster size or band count");
  GDALDriver* drv = GetGDALDriverManager()->GetDriverByName("GTiff");
  if (!drv) throw Error(component, "GDAL has no GTiff driver");
  CPLStringList co;
  co.SetNameValue("TILED", "YES");
  co.SetNameValue("BLOCKXSIZE", std::to_string(o.block_size).c_str());
  co.SetNameValue("BLOCKYSIZE", std::to_string(o.block_size).c_str());
  co.SetNameValue("COMPRESS", o.compress.c_str());
  if (o.compress != "JPEG" && o.compress != "WEBP" && o.compress != "NONE" && o.predictor > 1)
    co.SetNameValue("PREDICTOR", std::to_string(o.predictor).c_str());
  if (bands >= 3) co.SetNameValue("PHOTOMETRIC", o.compress == "JPEG" ? "YCBCR" : "RGB");
  if (o.compress == "JPEG" && bands == 4) co.SetNameValue("PHOTOMETRIC", "RGB");
  if (o.alpha || bands == 4) co.SetNameValue("ALPHA", "YES");
  const double raw = static_cast<double>(width) * height * bands;
  co.SetNameValue("BIGTIFF", raw > 3.9e9 ? "YES" : "NO");
  if (o.threads > 1) co.SetNameValue("NUM_THREADS", std::to_string(o.threads).c_str());
  for (const auto& kv : o.creation_options) {
    const auto eq = kv.find('=');
    if (eq == std::string::npos || eq == 0)
      throw Error(component, "creation option '" + kv + "' is not KEY=VALUE");
    co.SetNameValue(kv.substr(0, eq).c_str(), kv.substr(eq + 1).c_str());
  }
  clearGdalError();
  impl_->ds = drv->Create(impl_->out.tempPath().c_str(), width, height, bands, GDT_Byte, co.List());
  if (!impl_->ds) throwGdalError(component, "output " + path.string() + ": cannot create GeoTIFF");
  auto gt = world_from_pixel.toGdal();
  impl_->ds->SetGeoTransform(gt.data());
  impl_->ds->SetSpatialRef(&crs.ogr());
}

GeoTiffWriter::~GeoTiffWriter() = default;

void GeoTiffWriter::writeRows(int row0, int rows, const std::uint8_t* pixels) {
  writeWindow(0, row0, width_, rows, pixels);
}

void GeoTiffWriter::writeWindow(int x0, int y0, int w, int h, const std::uint8_t* pixels) {
  if (!impl_->ds) throw Error(impl_->component, "GeoTIFF already closed");
  clearGdalError();
  const CPLErr err = impl_->ds->RasterIO(
      GF_Write, x0, y0, w, h, const_cast<std::uint8_t*>(pixels), w, h, GDT_Byte, bands_, nullptr,
      bands_, static_cast<GSpacing>(bands_) * w, 1, nullptr);
  if (err != CE_None)
    throwGdalError(impl_->component, "output " + impl_->out.target().string() + ": write failed");
}

void GeoTiffWriter::close() {
  if (!impl_->ds) return;
  clearGdalError();
  GDALClose(impl_->ds);  // flushes; failures are reported through CPLError
  impl_->ds = nullptr;
  if (CPLGetLastErrorType() == CE_Failure || CPLGetLastErrorType() == CE_Fatal)
    throwGdalError(impl_->component, "output " + impl_->out.target().string() + ": close failed");
  impl_->out.commit();
}

}  // namespace cvml::geo
