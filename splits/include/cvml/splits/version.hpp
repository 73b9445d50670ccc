#pragma once
// The project version recorded in every manifest (kept in step with CMake's project(VERSION)).
namespace cvml::splits {
inline constexpr const char* kVersion = CVML_VERSION_STRING;
}  // namespace cvml::splits
