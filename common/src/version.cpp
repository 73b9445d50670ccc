#include "cvml/common/version.hpp"

namespace cvml {
const char* const kVersion = CVML_VERSION_STRING;
}  // namespace cvml
