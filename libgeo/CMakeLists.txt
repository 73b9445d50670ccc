cvml_library(geo geo SOURCES
  src/affine.cpp
  src/control_points.cpp
  src/crs.cpp
  src/gdal_support.cpp
  src/geodesic.cpp
  src/raster.cpp
  src/stitch.cpp
  src/stitch_register.cpp
  src/stitch_sources.cpp
  src/tile_warp.cpp
  src/utm.cpp
  src/web_mercator.cpp)
target_include_directories(cvml_geo PRIVATE ${GeographicLib_INCLUDE_DIRS})
target_link_libraries(cvml_geo PUBLIC cvml::common PRIVATE GDAL::GDAL TIFF::TIFF PkgConfig::LIBDEFLATE ${GeographicLib_LIBRARIES} opencv_core opencv_imgproc)
target_include_directories(cvml_geo SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
