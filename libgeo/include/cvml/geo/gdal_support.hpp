#pragma once
// The one adapter between GDAL's C error machinery and cvml.
//
// initGdal() registers the drivers once and installs a CPLError handler that forwards GDAL's
// messages into cvml's log (warnings as warnings, debug as debug). CE_Failure messages are kept
// at debug level because the cvml call that hit them throws a cvml::Error that carries the same
// text: nothing is printed twice. The handler catches everything: no exception crosses the C
// callback.

#include <string>
#include <string_view>

namespace cvml::geo {

// Idempotent and thread-safe. Every libgeo entry point that touches GDAL calls it.
void initGdal();

// GDAL's last error message on this thread ("" when none) and a reset.
std::string lastGdalError();
void clearGdalError();

// Throws cvml::Error(component, context + ": " + GDAL's last message).
[[noreturn]] void throwGdalError(std::string_view component, std::string_view context);

}  // namespace cvml::geo
