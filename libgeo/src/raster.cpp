#include "cvml/geo/raster.hpp"

#include <gdal_priv.h>
#include <libdeflate.h>
#include <tiffio.h>

#include <algorithm>
#include <atomic>
#include <cmath>

#include "cvml/common/atomic_output.hpp"
#include "cvml/common/error.hpp"
#include "cvml/common/parallel.hpp"
#include "cvml/geo/gdal_support.hpp"

namespace cvml::geo {

namespace {

// GeoTiffOptions::own_deflate: compressed tiles written raw (TIFFWriteRawTile) into a GeoTIFF that
// GDAL created sparse (header, georeference, tile arrays, the internal mask's IFD). Tiles of one
// block row are compressed in parallel and written in tile order, so the bytes do not depend on
// the thread count. libtiff's errors reach CPLError through the handler GDAL installs.
class DeflateTiles {
 public:
  DeflateTiles(const std::string& path, int width, int height, int bands, bool mask, int threads, int level,
               const std::string& component)
      : path_(path),
        component_(component),
        W_(width),
        H_(height),
        spp_(bands),
        mask_(mask),
        threads_(std::max(1, threads)),
        level_(level) {
    if (level < 1 || level > 12) throw Error(component, "DEFLATE level must be in 1..12");
    clearGdalError();
    tif_ = TIFFOpen(path.c_str(), "r+");
    if (!tif_) throwGdalError(component, "output " + path + ": cannot reopen the GeoTIFF");
    std::uint32_t tw = 0, th = 0;
    std::uint16_t comp = 0, pred = 1, spp = 0, bits = 0, planar = 0;
    TIFFGetField(tif_, TIFFTAG_TILEWIDTH, &tw);
    TIFFGetField(tif_, TIFFTAG_TILELENGTH, &th);
    TIFFGetField(tif_, TIFFTAG_COMPRESSION, &comp);
    TIFFGetFieldDefaulted(tif_, TIFFTAG_PREDICTOR, &pred);
    TIFFGetField(tif_, TIFFTAG_SAMPLESPERPIXEL, &spp);
    TIFFGetField(tif_, TIFFTAG_BITSPERSAMPLE, &bits);
    TIFFGetFieldDefaulted(tif_, TIFFTAG_PLANARCONFIG, &planar);
    if (tw != th || tw == 0 || comp != COMPRESSION_ADOBE_DEFLATE || spp != bands || bits != 8 ||
        planar != PLANARCONFIG_CONTIG || (pred != 1 && pred != 2))
      throw Error(component, "output " + path + ": unexpected GeoTIFF layout for the DEFLATE writer");
    block_ = static_cast<int>(tw);
    predictor_ = pred;
    tiles_x_ = (W_ + block_ - 1) / block_;
    rows_.assign(static_cast<std::size_t>(block_) * W_ * spp_, 0);
    if (mask_) masks_.assign(static_cast<std::size_t>(block_) * W_, 0);
  }
  ~DeflateTiles() {
    if (tif_) TIFFClose(tif_);
  }

  void rows(int row0, int n, const std::uint8_t* px) { feed(row0, n, px, false); }
  void maskRows(int row0, int n, const std::uint8_t* m) { feed(row0, n, m, true); }

  // Writes the mask's tiles (kept compressed in memory: a few bytes per mostly valid tile) and closes.
  void finish() {
    if (next_row_ != H_ || (mask_ && next_mask_row_ != H_))
      throw Error(component_, "output " + path_ + ": closed before every row was written");
    clearGdalError();
    if (!TIFFFlush(tif_)) throwGdalError(component_, "output " + path_ + ": write failed");
    if (mask_) {
      if (!TIFFSetDirectory(tif_, 1)) throwGdalError(component_, "output " + path_ + ": no mask directory");
      std::uint32_t tw = 0;
      std::uint16_t comp = 0, bits = 0, pred = 1;
      TIFFGetField(tif_, TIFFTAG_TILEWIDTH, &tw);
      TIFFGetField(tif_, TIFFTAG_COMPRESSION, &comp);
      TIFFGetField(tif_, TIFFTAG_BITSPERSAMPLE, &bits);
      TIFFGetFieldDefaulted(tif_, TIFFTAG_PREDICTOR, &pred);
      if (static_cast<int>(tw) != block_ || comp != COMPRESSION_ADOBE_DEFLATE || bits != 1 || pred != 1)
        throw Error(component_, "output " + path_ + ": unexpected mask layout for the DEFLATE writer");
      for (std::size_t t = 0; t < mask_tiles_.size(); ++t)
        if (TIFFWriteRawTile(tif_, static_cast<std::uint32_t>(t), mask_tiles_[t].data(),
                             static_cast<tmsize_t>(mask_tiles_[t].size())) < 0)
          throwGdalError(component_, "output " + path_ + ": mask write failed");
      if (!TIFFFlush(tif_)) throwGdalError(component_, "output " + path_ + ": write failed");
    }
    TIFFClose(tif_);
    tif_ = nullptr;
    if (CPLGetLastErrorType() == CE_Failure) throwGdalError(component_, "output " + path_ + ": close failed");
  }

 private:
  void feed(int row0, int n, const std::uint8_t* src, bool mask) {
    int& next = mask ? next_mask_row_ : next_row_;
    if (row0 != next || n < 0 || row0 + n > H_)
      throw Error(component_, "output " + path_ + ": rows must be written in order (DEFLATE writer)");
    std::vector<std::uint8_t>& buf = mask ? masks_ : rows_;
    const std::size_t row_bytes = static_cast<std::size_t>(W_) * (mask ? 1 : spp_);
    while (n > 0) {
      const int in_block = next % block_, take = std::min(n, block_ - in_block);
      std::copy_n(src, row_bytes * take, buf.data() + row_bytes * in_block);
      src += row_bytes * take;
      next += take;
      n -= take;
      if (next % block_ == 0 || next == H_) {
        const int r0 = (next - 1) / block_ * block_;
        flushBlockRow(r0, next - r0, mask);
      }
    }
  }

  // Compresses the tiles of the block row starting at row r0 (n rows valid) and writes them.
  void flushBlockRow(int r0, int n, bool mask) {
    std::vector<std::vector<std::uint8_t>> out(tiles_x_);
    std::atomic<bool> failed{false};
    const int workers = std::min(threads_, tiles_x_);
    const auto work = [&](int k) {
      libdeflate_compressor* c = libdeflate_alloc_compressor(level_);
      if (!c) {
        failed = true;
        return;
      }
      const std::size_t tile_row = mask ? (block_ + 7) / 8 : static_cast<std::size_t>(block_) * spp_;
      std::vector<std::uint8_t> tile(tile_row * block_);
      for (int tx = k; tx < tiles_x_; tx += workers) {
        std::fill(tile.begin(), tile.end(), 0);
        const int x0 = tx * block_, w = std::min(block_, W_ - x0);
        for (int y = 0; y < n; ++y) {
          std::uint8_t* t = tile.data() + tile_row * y;
          if (mask) {
            const std::uint8_t* m = masks_.data() + static_cast<std::size_t>(y) * W_ + x0;
            for (int x = 0; x < w; ++x)
              if (m[x]) t[x >> 3] |= static_cast<std::uint8_t>(0x80u >> (x & 7));
          } else {
            std::copy_n(rows_.data() + (static_cast<std::size_t>(y) * W_ + x0) * spp_,
                        static_cast<std::size_t>(w) * spp_, t);
            if (predictor_ == 2)
              for (std::size_t i = tile_row - 1; i >= static_cast<std::size_t>(spp_); --i) t[i] -= t[i - spp_];
          }
        }
        // Rows below the image (last block row): zeros, as the predictor leaves them.
        std::vector<std::uint8_t>& o = out[tx];
        o.resize(libdeflate_zlib_compress_bound(c, tile.size()));
        o.resize(libdeflate_zlib_compress(c, tile.data(), tile.size(), o.data(), o.size()));
      }
      libdeflate_free_compressor(c);
    };
    parallelFor(static_cast<std::size_t>(workers), workers, [&work](std::size_t k) { work(static_cast<int>(k)); });
    if (failed) throw Error(component_, "output " + path_ + ": out of memory for the DEFLATE compressor");
    const int by = r0 / block_;
    if (mask) {
      for (auto& o : out) mask_tiles_.push_back(std::move(o));
      return;
    }
    clearGdalError();
    for (int tx = 0; tx < tiles_x_; ++tx) {
      const std::uint32_t idx =
          TIFFComputeTile(tif_, static_cast<std::uint32_t>(tx * block_), static_cast<std::uint32_t>(by * block_), 0, 0);
      if (TIFFWriteRawTile(tif_, idx, out[tx].data(), static_cast<tmsize_t>(out[tx].size())) < 0)
        throwGdalError(component_, "output " + path_ + ": write failed");
    }
  }

  std::string path_, component_;
  int W_, H_, spp_;
  bool mask_;
  int threads_, level_;
  TIFF* tif_ = nullptr;
  int block_ = 0, predictor_ = 1, tiles_x_ = 0;
  std::vector<std::uint8_t> rows_, masks_;  // the block row being filled
  int next_row_ = 0, next_mask_row_ = 0;
  std::vector<std::vector<std::uint8_t>> mask_tiles_;
};

}  // namespace

struct GeoTiffWriter::Impl {
  std::string component;
  AtomicOutput out;
  GDALDataset* ds = nullptr;
  std::unique_ptr<DeflateTiles> own;  // GeoTiffOptions::own_deflate
  bool own_finished = false;
  Impl(const std::filesystem::path& p, bool overwrite, const std::string& c) : component(c), out(p, overwrite, c) {}
  ~Impl() {
    own.reset();
    if (ds) GDALClose(ds);
  }
};

void writeFloatGeoTiff(const std::filesystem::path& path, int width, int height, const float* values,
                       const GeoTransform& world_from_pixel, const Crs& crs, const std::string& description,
                       bool overwrite, const std::string& component) {
  initGdal();
  if (width <= 0 || height <= 0) throw Error(component, "output " + path.string() + ": bad raster size");
  GDALDriver* drv = GetGDALDriverManager()->GetDriverByName("GTiff");
  if (!drv) throw Error(component, "GDAL has no GTiff driver");
  AtomicOutput out(path, overwrite, component);
  CPLStringList co;
  co.SetNameValue("COMPRESS", "DEFLATE");
  co.SetNameValue("PREDICTOR", "3");
  clearGdalError();
  GDALDataset* ds = drv->Create(out.tempPath().c_str(), width, height, 1, GDT_Float32, co.List());
  if (!ds) throwGdalError(component, "output " + path.string() + ": cannot create GeoTIFF");
  auto gt = world_from_pixel.toGdal();
  ds->SetGeoTransform(gt.data());
  ds->SetSpatialRef(&crs.ogr());
  GDALRasterBand* band = ds->GetRasterBand(1);
  band->SetDescription(description.c_str());
  const CPLErr err =
      band->RasterIO(GF_Write, 0, 0, width, height, const_cast<float*>(values), width, height, GDT_Float32, 0, 0);
  GDALClose(ds);
  if (err != CE_None || CPLGetLastErrorType() == CE_Failure)
    throwGdalError(component, "output " + path.string() + ": write failed");
  out.commit();
}

bool BandFormat::operator==(const BandFormat& o) const {
  const bool nodata_same = nodata.has_value() == o.nodata.has_value() &&
                           (!nodata || *nodata == *o.nodata || (std::isnan(*nodata) && std::isnan(*o.nodata)));
  return nodata_same && colour == o.colour && description == o.description;
}

std::size_t RasterFormat::sampleBytes() const {
  return static_cast<std::size_t>(GDALGetDataTypeSizeBytes(static_cast<GDALDataType>(type)));
}

std::string RasterFormat::typeName() const {
  const char* n = GDALGetDataTypeName(static_cast<GDALDataType>(type));
  return n ? n : "Unknown";
}

bool RasterFormat::anyNodata() const {
  return std::any_of(bands.begin(), bands.end(), [](const BandFormat& b) { return b.nodata.has_value(); });
}

int dataTypeFromName(const std::string& name, const std::string& component) {
  for (const GDALDataType t :
       {GDT_Byte, GDT_UInt16, GDT_Int16, GDT_UInt32, GDT_Int32, GDT_UInt64, GDT_Int64, GDT_Float32, GDT_Float64})
    if (EQUAL(name.c_str(), GDALGetDataTypeName(t))) return static_cast<int>(t);
  throw Error(component, "data type '" + name +
                             "' is not one of Byte, UInt16, Int16, UInt32, Int32, UInt64, Int64, Float32, Float64");
}

namespace {

// The legacy constructor's layout: 8-bit grey, RGB or RGBA.
RasterFormat byteFormat(int bands, bool alpha) {
  RasterFormat f;
  f.bands.assign(std::max(bands, 0), BandFormat{});
  if (bands >= 3) {
    f.bands[0].colour = GCI_RedBand;
    f.bands[1].colour = GCI_GreenBand;
    f.bands[2].colour = GCI_BlueBand;
  } else if (bands >= 1) {
    f.bands[0].colour = GCI_GrayIndex;
  }
  if ((alpha || bands == 4) && bands >= 2) {
    f.bands.back().colour = GCI_AlphaBand;
    f.alpha_band = bands;
  }
  return f;
}

}  // namespace

GeoTiffWriter::GeoTiffWriter(const std::filesystem::path& path, int width, int height, int bands,
                             const GeoTransform& world_from_pixel, const Crs& crs, const GeoTiffOptions& o,
                             bool overwrite, const std::string& component)
    : GeoTiffWriter(
          path, width, height,
          (bands == 1 || bands == 3 || bands == 4)
              ? byteFormat(bands, o.alpha)
              : throw Error(component, "output " + path.string() + ": bad band count " + std::to_string(bands)),
          world_from_pixel, crs, o, overwrite, component) {}

GeoTiffWriter::GeoTiffWriter(const std::filesystem::path& path, int width, int height, const RasterFormat& format,
                             const GeoTransform& world_from_pixel, const Crs& crs, const GeoTiffOptions& o,
                             bool overwrite, const std::string& component)
    : impl_(std::make_unique<Impl>(path, overwrite, component)),
      width_(width),
      height_(height),
      bands_(format.count()),
      format_(format) {
  initGdal();
  const auto type = static_cast<GDALDataType>(format.type);
  if (width <= 0 || height <= 0 || bands_ < 1 || bands_ > 65535)
    throw Error(component, "output " + path.string() + ": bad raster size or band count");
  if (type == GDT_Unknown || GDALDataTypeIsComplex(type) || GDALGetDataTypeSizeBytes(type) <= 0)
    throw Error(component, "output " + path.string() + ": data type " + format.typeName() + " is not supported");
  // GeoTIFF keeps one nodata value (TIFFTAG_GDAL_NODATA) for all bands.
  for (const BandFormat& b : format.bands)
    if (!(BandFormat{b.nodata, 0, ""} == BandFormat{format.bands[0].nodata, 0, ""}))
      throw Error(component, "output " + path.string() +
                                 ": bands with different nodata values (GeoTIFF stores one for all bands)");
  const bool is_byte = type == GDT_Byte;
  const bool rgb = is_byte && bands_ >= 3 && format.bands[0].colour == GCI_RedBand &&
                   format.bands[1].colour == GCI_GreenBand && format.bands[2].colour == GCI_BlueBand;
  GDALDriver* drv = GetGDALDriverManager()->GetDriverByName("GTiff");
  if (!drv) throw Error(component, "GDAL has no GTiff driver");
  CPLStringList co;
  co.SetNameValue("TILED", "YES");
  co.SetNameValue("BLOCKXSIZE", std::to_string(o.block_size).c_str());
  co.SetNameValue("BLOCKYSIZE", std::to_string(o.block_size).c_str());
  co.SetNameValue("COMPRESS", o.compress.c_str());
  if (o.compress != "JPEG" && o.compress != "WEBP" && o.compress != "NONE" && o.predictor > 1)
    co.SetNameValue("PREDICTOR", GDALDataTypeIsFloating(type) ? "3" : std::to_string(o.predictor).c_str());
  if (rgb)
    co.SetNameValue("PHOTOMETRIC", o.compress == "JPEG" && bands_ == 3 ? "YCBCR" : "RGB");
  else if (bands_ > 1)
    co.SetNameValue("PHOTOMETRIC", "MINISBLACK");
  if (format.alpha_band == bands_ && bands_ > 1) co.SetNameValue("ALPHA", "YES");
  const double raw = static_cast<double>(width) * height * format.pixelBytes();
  co.SetNameValue("BIGTIFF", raw > 3.9e9 ? "YES" : "NO");
  // The own DEFLATE path lays the file out through GDAL too, so options that only shape the
  // container (BIGTIFF) keep it; any other option is GDAL's to apply.
  const bool own = o.own_deflate && o.compress == "DEFLATE" && is_byte && format.palette.empty() &&
                   (bands_ == 1 || bands_ == 3 || bands_ == 4) &&
                   std::all_of(o.creation_options.begin(), o.creation_options.end(),
                               [](const std::string& kv) { return kv.rfind("BIGTIFF=", 0) == 0; });
  if (own)
    co.SetNameValue("SPARSE_OK", "TRUE");
  else if (o.threads > 1)
    co.SetNameValue("NUM_THREADS", std::to_string(o.threads).c_str());
  for (const auto& kv : o.creation_options) {
    const auto eq = kv.find('=');
    if (eq == std::string::npos || eq == 0) throw Error(component, "creation option '" + kv + "' is not KEY=VALUE");
    co.SetNameValue(kv.substr(0, eq).c_str(), kv.substr(eq + 1).c_str());
  }
  clearGdalError();
  impl_->ds = drv->Create(impl_->out.tempPath().c_str(), width, height, bands_, type, co.List());
  if (!impl_->ds) throwGdalError(component, "output " + path.string() + ": cannot create GeoTIFF");
  auto gt = world_from_pixel.toGdal();
  impl_->ds->SetGeoTransform(gt.data());
  impl_->ds->SetSpatialRef(&crs.ogr());
  for (int b = 1; b <= bands_; ++b) {
    const BandFormat& bf = format.bands[b - 1];
    GDALRasterBand* band = impl_->ds->GetRasterBand(b);
    if (bf.nodata) band->SetNoDataValue(*bf.nodata);
    if (!bf.description.empty()) band->SetDescription(bf.description.c_str());
    // Colours the photometric tag already says are left alone (GTiff would otherwise move them into
    // an .aux.xml beside the file).
    if (bf.colour != GCI_Undefined && band->GetColorInterpretation() != static_cast<GDALColorInterp>(bf.colour))
      band->SetColorInterpretation(static_cast<GDALColorInterp>(bf.colour));
  }
  if (!format.palette.empty()) {
    GDALColorTable table;
    for (std::size_t i = 0; i < format.palette.size(); ++i) {
      const auto& e = format.palette[i];
      const GDALColorEntry c{e[0], e[1], e[2], e[3]};
      table.SetColorEntry(static_cast<int>(i), &c);
    }
    if (impl_->ds->GetRasterBand(1)->SetColorTable(&table) != CE_None)
      throwGdalError(component, "output " + path.string() + ": cannot write the palette");
  }
  if (o.mask) {
    CPLSetThreadLocalConfigOption("GDAL_TIFF_INTERNAL_MASK", "YES");
    const CPLErr err = impl_->ds->CreateMaskBand(GMF_PER_DATASET);
    CPLSetThreadLocalConfigOption("GDAL_TIFF_INTERNAL_MASK", nullptr);
    if (err != CE_None) throwGdalError(component, "output " + path.string() + ": cannot create the mask band");
  }
  if (own) {
    // GDAL has laid out the file (SPARSE_OK: no tile data); from here libtiff writes raw tiles.
    clearGdalError();
    GDALClose(impl_->ds);
    impl_->ds = nullptr;
    if (CPLGetLastErrorType() == CE_Failure)
      throwGdalError(component, "output " + path.string() + ": cannot create GeoTIFF");
    impl_->own = std::make_unique<DeflateTiles>(impl_->out.tempPath().string(), width, height, bands_, o.mask,
                                                o.threads, o.deflate_level, component);
  }
}

void GeoTiffWriter::writeMaskRows(int row0, int rows, const std::uint8_t* mask) {
  if (impl_->own && !impl_->own_finished) return impl_->own->maskRows(row0, rows, mask);
  if (!impl_->ds) throw Error(impl_->component, "GeoTIFF already closed");
  clearGdalError();
  GDALRasterBand* m = impl_->ds->GetRasterBand(1)->GetMaskBand();
  if (m->RasterIO(GF_Write, 0, row0, width_, rows, const_cast<std::uint8_t*>(mask), width_, rows, GDT_Byte, 1, width_,
                  nullptr) != CE_None)
    throwGdalError(impl_->component, "output " + impl_->out.target().string() + ": mask write failed");
}

GeoTiffWriter::~GeoTiffWriter() = default;

void GeoTiffWriter::writeRows(int row0, int rows, const void* pixels) {
  if (impl_->own && !impl_->own_finished) return impl_->own->rows(row0, rows, static_cast<const std::uint8_t*>(pixels));
  writeWindow(0, row0, width_, rows, pixels);
}

void GeoTiffWriter::writeWindow(int x0, int y0, int w, int h, const void* pixels) {
  if (impl_->own) throw Error(impl_->component, "the DEFLATE writer takes whole rows in order (writeRows)");
  if (!impl_->ds) throw Error(impl_->component, "GeoTIFF already closed");
  clearGdalError();
  const auto sample = static_cast<GSpacing>(format_.sampleBytes());
  const CPLErr err = impl_->ds->RasterIO(GF_Write, x0, y0, w, h, const_cast<void*>(pixels), w, h,
                                         static_cast<GDALDataType>(format_.type), bands_, nullptr, sample * bands_,
                                         sample * bands_ * w, sample, nullptr);
  if (err != CE_None) throwGdalError(impl_->component, "output " + impl_->out.target().string() + ": write failed");
}

void GeoTiffWriter::buildOverviews() {
  if (impl_->own && !impl_->own_finished) {
    impl_->own->finish();
    impl_->own_finished = true;
    clearGdalError();
    impl_->ds = static_cast<GDALDataset*>(GDALOpen(impl_->out.tempPath().c_str(), GA_Update));
    if (!impl_->ds) throwGdalError(impl_->component, "output " + impl_->out.target().string() + ": cannot reopen");
  }
  if (!impl_->ds) throw Error(impl_->component, "GeoTIFF already closed");
  std::vector<int> levels;
  for (int f = 2; std::max(width_, height_) / f >= 256; f *= 2) levels.push_back(f);
  if (levels.empty()) return;
  clearGdalError();
  if (impl_->ds->BuildOverviews("AVERAGE", static_cast<int>(levels.size()), levels.data(), 0, nullptr, nullptr,
                                nullptr) != CE_None)
    throwGdalError(impl_->component, "output " + impl_->out.target().string() + ": overviews failed");
}

void GeoTiffWriter::close() {
  if (impl_->own && !impl_->own_finished) {
    impl_->own->finish();
    impl_->own_finished = true;
    impl_->out.commit();
    return;
  }
  if (!impl_->ds) return;
  clearGdalError();
  GDALClose(impl_->ds);  // flushes; failures are reported through CPLError
  impl_->ds = nullptr;
  if (CPLGetLastErrorType() == CE_Failure || CPLGetLastErrorType() == CE_Fatal)
    throwGdalError(impl_->component, "output " + impl_->out.target().string() + ": close failed");
  impl_->out.commit();
}

}  // namespace cvml::geo

#include <cstring>
#include <functional>
#include <list>
#include <mutex>
#include <unordered_map>

namespace cvml::geo {

struct RasterReader::Impl {
  std::filesystem::path path;
  std::string component;
  int width = 0, height = 0, bands = 0, block_w = 256, block_h = 256;
  int colour_bands = 3;
  int alpha_band = 0;      // 1-based, 0 = none
  bool mask_band = false;  // a per-dataset mask band (e.g. cvml-stitch's internal mask)
  bool has_nodata = false;
  double nodata = 0;
  GeoTransform gt;
  std::unique_ptr<Crs> crs;
  std::size_t cache_bytes;

  struct Block {
    std::vector<std::uint8_t> rgb, mask;
    int w = 0, h = 0;
  };
  using Key = std::uint64_t;
  std::mutex cache_mutex;
  std::list<Key> lru;  // front = most recent
  std::unordered_map<Key, std::pair<std::shared_ptr<const Block>, std::list<Key>::iterator>> cache;
  std::size_t cached = 0;

  std::mutex pool_mutex;
  std::vector<GDALDataset*> pool;

  std::once_flag whole_once;
  std::vector<std::uint8_t> whole_mask, whole_rgbx;
  bool whole_ok = false;
  // An in-memory reader (RasterReader(InMemory)): the caller's pixels, no GDAL.
  const std::uint8_t* ext_rgbx = nullptr;
  const std::uint8_t* ext_mask = nullptr;

  ~Impl() {
    for (GDALDataset* ds : pool) GDALClose(ds);
  }

  GDALDataset* open() {
    clearGdalError();
    auto* ds = static_cast<GDALDataset*>(
        GDALOpenEx(path.c_str(), GDAL_OF_RASTER | GDAL_OF_READONLY, nullptr, nullptr, nullptr));
    if (!ds) throwGdalError(component, path.string() + ": cannot open raster");
    return ds;
  }
  GDALDataset* acquire() {
    {
      std::lock_guard<std::mutex> lock(pool_mutex);
      if (!pool.empty()) {
        GDALDataset* ds = pool.back();
        pool.pop_back();
        return ds;
      }
    }
    return open();
  }
  void release(GDALDataset* ds) {
    std::lock_guard<std::mutex> lock(pool_mutex);
    pool.push_back(ds);
  }

  std::shared_ptr<const Block> block(int bx, int by) {
    const Key key = (static_cast<Key>(by) << 32) | static_cast<Key>(bx);
    {
      std::lock_guard<std::mutex> lock(cache_mutex);
      auto it = cache.find(key);
      if (it != cache.end()) {
        lru.splice(lru.begin(), lru, it->second.second);
        return it->second.first;
      }
    }
    auto b = std::make_shared<Block>();
    const int x0 = bx * block_w, y0 = by * block_h;
    b->w = std::min(block_w, width - x0);
    b->h = std::min(block_h, height - y0);
    const std::size_t n = static_cast<std::size_t>(b->w) * b->h;
    b->rgb.resize(n * 3);
    b->mask.assign(n, 255);
    GDALDataset* ds = acquire();
    struct Release {
      Impl* self;
      GDALDataset* ds;
      ~Release() { self->release(ds); }
    } guard{this, ds};
    clearGdalError();
    int bandmap[3] = {1, colour_bands >= 3 ? 2 : 1, colour_bands >= 3 ? 3 : 1};
    if (ds->RasterIO(GF_Read, x0, y0, b->w, b->h, b->rgb.data(), b->w, b->h, GDT_Byte, 3, bandmap, 3,
                     static_cast<GSpacing>(3) * b->w, 1, nullptr) != CE_None)
      throwGdalError(component,
                     path.string() + ": read failed at block (" + std::to_string(bx) + ", " + std::to_string(by) + ")");
    if (alpha_band) {
      if (ds->GetRasterBand(alpha_band)
              ->RasterIO(GF_Read, x0, y0, b->w, b->h, b->mask.data(), b->w, b->h, GDT_Byte, 1, b->w, nullptr) !=
          CE_None)
        throwGdalError(component, path.string() + ": alpha read failed");
      for (auto& m : b->mask) m = m ? 255 : 0;
    } else if (mask_band) {
      if (ds->GetRasterBand(1)->GetMaskBand()->RasterIO(GF_Read, x0, y0, b->w, b->h, b->mask.data(), b->w, b->h,
                                                        GDT_Byte, 1, b->w, nullptr) != CE_None)
        throwGdalError(component, path.string() + ": mask read failed");
      for (auto& m : b->mask) m = m ? 255 : 0;
    } else if (has_nodata) {
      const auto nd = static_cast<std::uint8_t>(nodata);
      for (std::size_t i = 0; i < n; ++i)
        if (b->rgb[3 * i] == nd && (colour_bands < 3 || (b->rgb[3 * i + 1] == nd && b->rgb[3 * i + 2] == nd)))
          b->mask[i] = 0;
    }
    std::lock_guard<std::mutex> lock(cache_mutex);
    auto it = cache.find(key);
    if (it != cache.end()) return it->second.first;  // another thread decoded it meanwhile
    lru.push_front(key);
    cache.emplace(key, std::make_pair(b, lru.begin()));
    cached += n * 4;
    while (cached > cache_bytes && lru.size() > 1) {
      const Key old = lru.back();
      lru.pop_back();
      auto victim = cache.find(old);
      cached -= static_cast<std::size_t>(victim->second.first->w) * victim->second.first->h * 4;
      cache.erase(victim);
    }
    return b;
  }
};

RasterReader::RasterReader(const std::filesystem::path& path, const std::string& component, std::size_t cache_bytes)
    : impl_(std::make_unique<Impl>()) {
  initGdal();
  impl_->path = path;
  impl_->component = component;
  impl_->cache_bytes = cache_bytes;
  if (!std::filesystem::is_regular_file(path)) throw Error(component, path.string() + ": not found");
  GDALDataset* ds = impl_->open();
  impl_->pool.push_back(ds);
  impl_->width = ds->GetRasterXSize();
  impl_->height = ds->GetRasterYSize();
  impl_->bands = ds->GetRasterCount();
  if (impl_->bands < 1) throw Error(component, path.string() + ": raster has no bands");
  for (int b = 1; b <= impl_->bands; ++b)
    if (ds->GetRasterBand(b)->GetRasterDataType() != GDT_Byte)
      throw Error(component, path.string() + ": band " + std::to_string(b) + " is not 8-bit");
  impl_->colour_bands = impl_->bands >= 3 ? 3 : 1;
  for (int b = 1; b <= impl_->bands; ++b)
    if (ds->GetRasterBand(b)->GetColorInterpretation() == GCI_AlphaBand) impl_->alpha_band = b;
  if (!impl_->alpha_band && impl_->bands == 2) impl_->alpha_band = 2;
  const int flags = ds->GetRasterBand(1)->GetMaskFlags();
  impl_->mask_band =
      !impl_->alpha_band && (flags & GMF_PER_DATASET) && !(flags & (GMF_ALL_VALID | GMF_NODATA | GMF_ALPHA));
  int has = 0;
  impl_->nodata = ds->GetRasterBand(1)->GetNoDataValue(&has);
  impl_->has_nodata = has != 0;
  ds->GetRasterBand(1)->GetBlockSize(&impl_->block_w, &impl_->block_h);
  // Strip-organised files (one row per block) are read in taller chunks.
  if (impl_->block_h < 64) impl_->block_h = std::min(256, impl_->height);
  if (impl_->block_w < 64) impl_->block_w = std::min(1024, impl_->width);
  std::array<double, 6> g{};
  if (ds->GetGeoTransform(g.data()) != CE_None)
    throw Error(component, path.string() + ": no georeference (geotransform)");
  impl_->gt = GeoTransform::fromGdal(g);
  const OGRSpatialReference* srs = ds->GetSpatialRef();
  if (!srs) throw Error(component, path.string() + ": no coordinate reference system");
  char* wkt = nullptr;
  srs->exportToWkt(&wkt);
  impl_->crs = std::make_unique<Crs>(Crs::fromWkt(wkt ? wkt : ""));
  CPLFree(wkt);
}

RasterReader::~RasterReader() = default;
const std::filesystem::path& RasterReader::path() const {
  return impl_->path;
}
int RasterReader::width() const {
  return impl_->width;
}
int RasterReader::height() const {
  return impl_->height;
}
const GeoTransform& RasterReader::geoTransform() const {
  return impl_->gt;
}
const Crs& RasterReader::crs() const {
  return *impl_->crs;
}
bool RasterReader::hasMask() const {
  return impl_->alpha_band || impl_->mask_band || impl_->has_nodata;
}

namespace {
void parallelBands(int rows, int threads, const std::function<void(int, int)>& fn) {
  threads = std::max(1, std::min(threads, rows));
  parallelForRanges(static_cast<std::size_t>(rows), static_cast<std::size_t>(threads), threads,
                    [&fn](std::size_t b0, std::size_t b1, int) { fn(static_cast<int>(b0), static_cast<int>(b1)); });
}
}  // namespace

void RasterReader::decodeWholeInto(std::uint8_t* rgbx, std::uint8_t* mask, int threads) const {
  // Bands aligned to block rows, decoded in parallel, expanded to RGBX while cache-hot.
  const int bh = impl_->block_h, nb = (impl_->height + bh - 1) / bh, w = impl_->width;
  parallelBands(nb, threads, [&](int b0, int b1) {
    std::vector<std::uint8_t> rgb(static_cast<std::size_t>(w) * bh * 3);
    for (int b = b0; b < b1; ++b) {
      const int y0 = b * bh, y1 = std::min(impl_->height, y0 + bh);
      readWindow(0, y0, w, y1 - y0, rgb.data(), hasMask() ? mask + static_cast<std::size_t>(y0) * w : nullptr);
      std::uint8_t* out = rgbx + static_cast<std::size_t>(y0) * w * 4;
      const std::size_t m = static_cast<std::size_t>(w) * (y1 - y0);
      for (std::size_t i = 0; i < m; ++i) {
        const std::uint32_t v = rgb[3 * i] | (rgb[3 * i + 1] << 8) | (rgb[3 * i + 2] << 16);
        std::memcpy(out + 4 * i, &v, 4);  // little-endian: R, G, B, 0 in memory
      }
    }
  });
}

RasterReader::RasterReader(const InMemory& view) : impl_(std::make_unique<Impl>()) {
  if (view.width < 1 || view.height < 1 || !view.rgbx)
    throw Error("geo", view.path.string() + ": in-memory raster without pixels");
  impl_->path = view.path;
  impl_->component = "geo";
  impl_->width = view.width;
  impl_->height = view.height;
  impl_->bands = 3;
  impl_->gt = view.world_from_pixel;
  impl_->crs = std::make_unique<Crs>(Crs::fromWkt(view.crs_wkt));
  impl_->ext_rgbx = view.rgbx;
  impl_->ext_mask = view.mask;
  impl_->mask_band = view.mask != nullptr;
  impl_->cache_bytes = 0;
  std::call_once(impl_->whole_once, [] {});
  impl_->whole_ok = true;
}

const std::uint8_t* RasterReader::wholeRgbx(int threads) const {
  std::call_once(impl_->whole_once, [this, threads] {
    const std::size_t n = static_cast<std::size_t>(impl_->width) * impl_->height;
    if (n * (hasMask() ? 5 : 4) > impl_->cache_bytes) return;
    impl_->whole_rgbx.resize(n * 4);
    if (hasMask()) impl_->whole_mask.resize(n);
    decodeWholeInto(impl_->whole_rgbx.data(), impl_->whole_mask.data(), threads);
    // The blocks are no longer needed: free the cache.
    std::lock_guard<std::mutex> lock(impl_->cache_mutex);
    impl_->cache.clear();
    impl_->lru.clear();
    impl_->cached = 0;
    impl_->whole_ok = true;
  });
  if (impl_->ext_rgbx) return impl_->ext_rgbx;
  return impl_->whole_ok ? impl_->whole_rgbx.data() : nullptr;
}

const std::uint8_t* RasterReader::wholeMask() const {
  if (impl_->ext_rgbx) return impl_->ext_mask;
  return impl_->whole_ok && hasMask() ? impl_->whole_mask.data() : nullptr;
}

void RasterReader::readWindow(int x0, int y0, int w, int h, std::uint8_t* rgb, std::uint8_t* mask) const {
  std::memset(rgb, 0, static_cast<std::size_t>(w) * h * 3);
  if (mask) std::memset(mask, 0, static_cast<std::size_t>(w) * h);
  const int cx0 = std::max(0, x0), cy0 = std::max(0, y0);
  const int cx1 = std::min(impl_->width, x0 + w), cy1 = std::min(impl_->height, y0 + h);
  if (cx0 >= cx1 || cy0 >= cy1) return;
  if (impl_->ext_rgbx) {
    const auto n = static_cast<std::size_t>(cx1 - cx0);
    for (int y = cy0; y < cy1; ++y) {
      const std::size_t src = static_cast<std::size_t>(y) * impl_->width + cx0;   // first pixel in the raster
      const std::size_t dst = static_cast<std::size_t>(y - y0) * w + (cx0 - x0);  // ... and in the window
      for (std::size_t i = 0; i < n; ++i) std::memcpy(rgb + 3 * (dst + i), impl_->ext_rgbx + 4 * (src + i), 3);
      if (mask) {
        if (impl_->ext_mask)
          std::memcpy(mask + dst, impl_->ext_mask + src, n);
        else
          std::memset(mask + dst, 255, n);
      }
    }
    return;
  }
  const int bw = impl_->block_w, bh = impl_->block_h;
  for (int by = cy0 / bh; by <= (cy1 - 1) / bh; ++by)
    for (int bx = cx0 / bw; bx <= (cx1 - 1) / bw; ++bx) {
      const auto b = impl_->block(bx, by);
      const int ox = bx * bw, oy = by * bh;
      const int sx0 = std::max(cx0, ox), sx1 = std::min(cx1, ox + b->w);
      const int sy0 = std::max(cy0, oy), sy1 = std::min(cy1, oy + b->h);
      for (int y = sy0; y < sy1; ++y) {
        const std::size_t src = static_cast<std::size_t>(y - oy) * b->w + (sx0 - ox);
        const std::size_t dst = static_cast<std::size_t>(y - y0) * w + (sx0 - x0);
        std::memcpy(rgb + 3 * dst, b->rgb.data() + 3 * src, static_cast<std::size_t>(sx1 - sx0) * 3);
        if (mask) std::memcpy(mask + dst, b->mask.data() + src, static_cast<std::size_t>(sx1 - sx0));
      }
    }
}

}  // namespace cvml::geo
