#pragma once
// Atomic output folder: a tool that writes a whole tree (cvml-split, cvml-synth) builds it in a
// hidden temporary folder beside the target and renames it into place when complete. An
// existing target is refused unless `overwrite`; with it, the old tree is swapped out and
// removed only after the new one is in place. On error (destructor without commit) the
// temporary folder is removed: no half-written tree is ever left at the target name. SIGINT /
// SIGTERM remove it too, and a SIGKILL's leftover is removed by the next run (temporaries.hpp).
// With a `marker` (e.g. "manifest.json"), --overwrite replaces only a folder that holds that file
// (an output of the tool), or an empty one: never a folder of something else.

#include <filesystem>
#include <string>

#include "cvml/common/atomic_output.hpp"  // detail::AtomicTarget

namespace cvml {

class AtomicDirectory {
 public:
  AtomicDirectory(std::filesystem::path target, bool overwrite, std::string component, std::string marker = "");
  AtomicDirectory(const AtomicDirectory&) = delete;
  AtomicDirectory& operator=(const AtomicDirectory&) = delete;
  ~AtomicDirectory();

  // Write everything under here.
  const std::filesystem::path& tempPath() const { return t_.temp; }
  const std::filesystem::path& target() const { return t_.target; }
  void commit();

 private:
  detail::AtomicTarget t_;
};

}  // namespace cvml
