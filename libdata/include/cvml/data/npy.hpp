#pragma once
// A small, strict NumPy .npy reader and writer for 1-D float arrays (the RobotCar yaw files).
//
// Accepted on read: format version 1.0, 2.0 or 3.0; dtype '<f8' or '<f4' (little-endian float64
// or float32; '|' byte order is not valid for floats); fortran_order False (or True, which is the
// same for 1-D); shape (n,). Anything else -- big-endian, integers, 2-D, object arrays, a
// truncated payload, trailing bytes -- is a cvml::Error("npy", "<file>: <problem>").
// Written: version 1.0, '<f8', shape (n,), header padded to a multiple of 64 bytes, as NumPy does.

#include <filesystem>
#include <vector>

namespace cvml::data {

std::vector<double> readNpy1D(const std::filesystem::path& path);
void writeNpy1D(const std::filesystem::path& path, const std::vector<double>& values, bool overwrite);

// The exact bytes writeNpy1D writes (for hashing and tests).
std::vector<char> encodeNpy1D(const std::vector<double>& values);

}  // namespace cvml::data
