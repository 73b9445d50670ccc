#pragma once
// The version of this build: CMake's project(VERSION), recorded in every report and printed by
// each tool's --version. Defined in one object file (common/src/version.cpp) so that a version
// bump recompiles one file.
namespace cvml {
extern const char* const kVersion;
}  // namespace cvml
