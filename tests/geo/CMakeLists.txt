cvml_test_executable(geo SOURCES
  test_reference.cpp test_geodesic.cpp test_web_mercator.cpp test_affine.cpp test_control_points.cpp test_stitch.cpp test_stitch_formats.cpp test_geotiff_writer.cpp
  LIBS cvml::geo cvml::synth GDAL::GDAL)
add_dependencies(cvml_tests_geo cvml-synth cvml-stitch cvml-test-peak-rss)
