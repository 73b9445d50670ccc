#pragma once
// Atomic output folder: a tool that writes a whole tree (cvml-split, cvml-synth) builds it in a
// hidden temporary folder beside the target and renames it into place when complete. An
// existing target is refused unless `overwrite`; with it, the old tree is swapped out and
// removed only after the new one is in place. On error (destructor without commit) the
// temporary folder is removed: no half-written tree is ever left at the target name.

#include <filesystem>
#include <string>

namespace cvml {

class AtomicDirectory {
 public:
  AtomicDirectory(std::filesystem::path target, bool overwrite, std::string component);
  AtomicDirectory(const AtomicDirectory&) = delete;
  AtomicDirectory& operator=(const AtomicDirectory&) = delete;
  ~AtomicDirectory();

  // Write everything under here.
  const std::filesystem::path& tempPath() const { return temp_; }
  const std::filesystem::path& target() const { return target_; }
  void commit();

 private:
  std::filesystem::path target_;
  std::filesystem::path temp_;
  std::string component_;
  bool overwrite_;
  bool committed_ = false;
};

}  // namespace cvml
