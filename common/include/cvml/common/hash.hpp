#pragma once
// Content hashes: SHA-256 (OpenSSL) for manifests that users check by hand with sha256sum.

#include <filesystem>
#include <string>
#include <string_view>

namespace cvml {

// Lower-case hex SHA-256 of bytes / of a file's content (error names the file).
std::string sha256Hex(std::string_view bytes);
std::string sha256HexOfFile(const std::filesystem::path& path, std::string_view component);

}  // namespace cvml
