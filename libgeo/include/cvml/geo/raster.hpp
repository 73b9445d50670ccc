#pragma once
// GeoTIFF output through GDAL: tiled, compressed, georeferenced, written block by block so that
// a raster of any size is produced with bounded memory.
//
// Samples of any of GDAL's real data types (RasterFormat; 8-bit RGB by default), band-interleaved
// on disk (PHOTOMETRIC=RGB for 3 8-bit bands); callers hand over rows of pixel-interleaved samples
// (RGBRGB... or RGBA...) in the file's type. The file is written at a temporary path and renamed
// into place by close() (atomic output).

#include <array>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "cvml/geo/affine.hpp"
#include "cvml/geo/crs.hpp"

namespace cvml::geo {

// One band of a raster: its nodata value (none = every value is data), colour interpretation and
// description, as GDAL reports them.
struct BandFormat {
  std::optional<double> nodata;
  int colour = 0;           // a GDALColorInterp value (0 = GCI_Undefined)
  std::string description;  // "" = none
  bool operator==(const BandFormat& o) const;
};

// What a raster's pixels are. `type` is a GDALDataType value (so that this header needs no GDAL
// include): GDT_Byte = 1 ... GDT_Float64 = 7, GDT_UInt64 = 12, GDT_Int64 = 13; complex types are
// not imagery and are refused where a RasterFormat is built.
struct RasterFormat {
  int type = 1;                               // GDT_Byte
  std::vector<BandFormat> bands{3};           // in file order
  std::vector<std::array<short, 4>> palette;  // band 1's colour table (RGBA entries); empty = none
  int alpha_band = 0;                         // 1-based index of the alpha band (GCI_AlphaBand), 0 = none
  int count() const { return static_cast<int>(bands.size()); }
  std::size_t sampleBytes() const;  // bytes of one sample of `type`
  std::size_t pixelBytes() const { return sampleBytes() * bands.size(); }
  std::string typeName() const;  // GDAL's name: "Byte", "Int16", "Float32", ...
  bool anyNodata() const;
};

// GDAL's data type of a name as gdal_translate's -ot takes it ("Byte", "UInt16", "Int16", "UInt32",
// "Int32", "UInt64", "Int64", "Float32", "Float64"; any case); throws cvml::Error(component, ...).
int dataTypeFromName(const std::string& name, const std::string& component);

struct GeoTiffOptions {
  int block_size = 512;                       // internal tile size, px (multiple of 16)
  std::string compress = "DEFLATE";           // DEFLATE | ZSTD | LZW | JPEG | WEBP | NONE
  int predictor = 2;                          // horizontal differencing for DEFLATE/ZSTD/LZW (1 = none)
  bool alpha = false;                         // last band is alpha (EXTRASAMPLES=unassociated alpha)
  bool mask = false;                          // an internal per-dataset mask band (1 bit, deflated)
  std::vector<std::string> creation_options;  // extra GDAL KEY=VALUE options, applied last
  int threads = 1;                            // GDAL's NUM_THREADS for compression
  // DEFLATE written by cvml itself (libdeflate at level 6 -- zlib level 6's ratio; through
  // libtiff, GDAL's default ZLEVEL=6 runs libdeflate at level 7: ~2.5 % smaller files for twice
  // the CPU), `threads` tiles at a time, raw tile writes into the GeoTIFF that GDAL laid out.
  // Applies to COMPRESS=DEFLATE with no creation_options but BIGTIFF=; then rows must come in order, full
  // width (writeRows), and the file is byte-identical for any thread count.
  bool own_deflate = false;
  int deflate_level = 6;  // own_deflate: libdeflate level, 1..12
};

// One band of float32 values (row-major, width * height) as a DEFLATE GeoTIFF on `world_from_pixel`
// (any affine, rotated ones included) in `crs`, written atomically; `description` names the band.
// For rasters that are not imagery: cvml-eval's heat maps.
void writeFloatGeoTiff(const std::filesystem::path& path, int width, int height, const float* values,
                       const GeoTransform& world_from_pixel, const Crs& crs, const std::string& description,
                       bool overwrite, const std::string& component);

class GeoTiffWriter {
 public:
  // 8-bit, bands: 1, 3 or 4. BigTIFF is chosen when the uncompressed size could exceed 4 GB.
  GeoTiffWriter(const std::filesystem::path& path, int width, int height, int bands,
                const GeoTransform& world_from_pixel, const Crs& crs, const GeoTiffOptions& options, bool overwrite,
                const std::string& component);
  // Any RasterFormat: its type, bands (nodata, colour interpretation, descriptions; an alpha band
  // as EXTRASAMPLES=unassociated alpha) and palette are written. own_deflate applies to 8-bit only;
  // the PREDICTOR of floating-point data is 3 (floating-point differencing) where 2 is asked.
  GeoTiffWriter(const std::filesystem::path& path, int width, int height, const RasterFormat& format,
                const GeoTransform& world_from_pixel, const Crs& crs, const GeoTiffOptions& options, bool overwrite,
                const std::string& component);
  ~GeoTiffWriter();
  GeoTiffWriter(const GeoTiffWriter&) = delete;
  GeoTiffWriter& operator=(const GeoTiffWriter&) = delete;

  int width() const { return width_; }
  int height() const { return height_; }
  int bands() const { return bands_; }
  const RasterFormat& format() const { return format_; }

  // Writes `rows` full rows starting at `row0`; `pixels` holds rows*width*bands interleaved
  // samples of the format's type. (With own_deflate: in order, top to bottom.)
  void writeRows(int row0, int rows, const void* pixels);
  // Writes a window (x0, y0, w, h) of interleaved samples.
  void writeWindow(int x0, int y0, int w, int h, const void* pixels);
  // Mask rows (0 = nodata, 255 = valid), with GeoTiffOptions::mask.
  void writeMaskRows(int row0, int rows, const std::uint8_t* mask);
  // Internal overviews (2, 4, 8, ... until < 256 px), "AVERAGE" resampling; before close().
  void buildOverviews();
  // Flushes, closes and renames into place. Without close() the destructor discards the file.
  void close();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int width_, height_, bands_;
  RasterFormat format_;
};

}  // namespace cvml::geo

namespace cvml::geo {

// A georeferenced 8-bit raster opened for random window reads from many threads.
//
// Decoded blocks go through one LRU cache shared by all threads (bounded by cache_bytes), so a
// tile of a compressed GeoTIFF is decoded once however many patches overlap it. GDAL handles
// are pooled: one per concurrently reading thread (GDAL datasets are not thread-safe).
// Pixels: RGB interleaved. One-band rasters are expanded to grey RGB; an alpha band, a per-dataset
// mask band (as cvml-stitch writes) or the nodata value of band 1 defines the validity mask.
// Outside the raster: black, mask 0.
class RasterReader {
 public:
  RasterReader(const std::filesystem::path& path, const std::string& component,
               std::size_t cache_bytes = std::size_t{512} << 20);
  ~RasterReader();
  RasterReader(const RasterReader&) = delete;
  RasterReader& operator=(const RasterReader&) = delete;

  const std::filesystem::path& path() const;
  int width() const;
  int height() const;
  const GeoTransform& geoTransform() const;  // world_from_pixel in crs()
  const Crs& crs() const;
  bool hasMask() const;  // alpha band, per-dataset mask band or nodata value present

  // Window [x0, x0 + w) x [y0, y0 + h): rgb gets w*h*3 bytes, mask (optional) w*h bytes
  // (255 = valid). Thread-safe.
  void readWindow(int x0, int y0, int w, int h, std::uint8_t* rgb, std::uint8_t* mask) const;

  // The whole raster decoded in memory as 4 bytes per pixel (R, G, B, 0; row stride width*4: one
  // 32-bit load per pixel for SIMD kernels), when it fits the cache budget: decoded on the first
  // call (thread-safe; `threads` decode bands of blocks in parallel), nullptr when too large.
  // wholeMask() is nullptr when the raster has no mask (every pixel valid) or before wholeRgbx().
  const std::uint8_t* wholeRgbx(int threads = 1) const;
  const std::uint8_t* wholeMask() const;

  // Decodes the whole raster into caller-owned memory in wholeRgbx()'s layout: rgbx gets
  // width*height*4 bytes, mask (when hasMask(), else ignored) width*height bytes. For memory that
  // other processes share (the loader's mosaic).
  void decodeWholeInto(std::uint8_t* rgbx, std::uint8_t* mask, int threads = 1) const;

  // A reader over a raster already decoded in memory (decodeWholeInto's layout), e.g. mapped
  // read-only from another process: no file or GDAL handle is opened. The memory must outlive
  // the reader; mask nullptr = every pixel valid.
  struct InMemory {
    std::filesystem::path path;  // for messages
    int width = 0, height = 0;
    GeoTransform world_from_pixel;
    std::string crs_wkt;
    const std::uint8_t* rgbx = nullptr;
    const std::uint8_t* mask = nullptr;
  };
  explicit RasterReader(const InMemory& view);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace cvml::geo
