#include "cvml/geo/gdal_support.hpp"

#include <cpl_error.h>
#include <gdal.h>

#include <mutex>

#include "cvml/common/error.hpp"
#include "cvml/common/log.hpp"

namespace cvml::geo {

namespace {
void CPL_STDCALL routeGdalError(CPLErr level, CPLErrorNum code, const char* message) noexcept {
  try {
    const char* text = message ? message : "";
    switch (level) {
      case CE_None:
      case CE_Debug:
        log::debug("gdal: {}", text);
        break;
      case CE_Warning:
        log::warn("gdal: {}", text);
        break;
      case CE_Failure:
      case CE_Fatal:
        log::debug("gdal: error {}: {}", static_cast<int>(code), text);
        break;
    }
  } catch (...) {
    // Logging must never throw through GDAL's C stack.
  }
}
}  // namespace

void initGdal() {
  static std::once_flag once;
  std::call_once(once, [] {
    GDALAllRegister();
    CPLSetErrorHandler(routeGdalError);
  });
}

std::string lastGdalError() {
  const char* msg = CPLGetLastErrorMsg();
  return msg ? msg : "";
}

void clearGdalError() {
  CPLErrorReset();
}

void throwGdalError(std::string_view component, std::string_view context) {
  std::string msg = lastGdalError();
  CPLErrorReset();
  throw Error(component, std::string(context) + ": " + (msg.empty() ? "GDAL failed" : msg));
}

}  // namespace cvml::geo
