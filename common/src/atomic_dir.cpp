#include "cvml/common/atomic_dir.hpp"

#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <system_error>

#include "cvml/common/error.hpp"
#include "cvml/common/temporaries.hpp"

namespace fs = std::filesystem;

namespace cvml {

namespace {
fs::path sibling(const fs::path& target, const std::string& tag) {
  static std::atomic<unsigned> counter{0};
  fs::path parent = target.parent_path();
  if (parent.empty()) parent = ".";
  return parent / ("." + target.filename().string() + ".cvml-" + tag + "-" + temporaries::processTag() + "-" +
                   std::to_string(counter++));
}
}  // namespace

AtomicDirectory::AtomicDirectory(fs::path target, bool overwrite, std::string component, std::string marker)
    : target_(std::move(target)), component_(std::move(component)), overwrite_(overwrite) {
  while (!target_.empty() && target_.filename().empty()) target_ = target_.parent_path();  // "out/"
  if (target_.empty()) throw Error(component_, "output folder name is empty");
  std::error_code ec;
  if (fs::exists(target_, ec)) {
    if (!fs::is_directory(target_, ec))
      throw Error(component_, "output " + target_.string() + ": exists and is not a folder");
    if (!overwrite_)
      throw Error(component_, "output " + target_.string() + ": already exists (use --overwrite to replace it)");
    if (!marker.empty() && !fs::exists(target_ / marker, ec) && !fs::is_empty(target_, ec))
      throw Error(component_, "output " + target_.string() + ": exists and holds no " + marker +
                                  ", so it is not an output of this tool; refusing to replace it");
  }
  fs::path parent = target_.parent_path();
  if (parent.empty()) parent = ".";
  if (!fs::is_directory(parent, ec))
    throw Error(component_, "output " + target_.string() + ": folder " + parent.string() + " does not exist");
  if (::access(parent.c_str(), W_OK | X_OK) != 0)
    throw Error(component_, "output " + target_.string() + ": folder " + parent.string() + " is not writable");
  temporaries::removeStale(target_);
  temp_ = sibling(target_, "tmp");
  fs::create_directory(temp_, ec);
  if (ec)
    throw Error(component_, "output " + target_.string() + ": cannot create " + temp_.string() + ": " + ec.message());
  registration_ = temporaries::registerPath(temp_, true);
}

AtomicDirectory::~AtomicDirectory() {
  if (!committed_) {
    std::error_code ec;
    fs::remove_all(temp_, ec);
  }
  temporaries::unregister(registration_);
}

void AtomicDirectory::commit() {
  if (committed_) return;
  std::error_code ec;
  fs::path old;
  if (fs::exists(target_, ec)) {
    if (!overwrite_)
      throw Error(component_,
                  "output " + target_.string() + ": appeared while writing (use --overwrite to replace it)");
    old = sibling(target_, "old");
    fs::rename(target_, old, ec);
    if (ec)
      throw Error(component_, "output " + target_.string() + ": cannot move the old folder aside: " + ec.message());
  }
  fs::rename(temp_, target_, ec);
  if (ec) {
    if (!old.empty()) fs::rename(old, target_, ec);
    throw Error(component_, "output " + target_.string() + ": cannot rename the new folder into place");
  }
  committed_ = true;
  temporaries::unregister(registration_);
  registration_ = -1;
  if (!old.empty()) {
    const int id = temporaries::registerPath(old, true);
    fs::remove_all(old, ec);
    temporaries::unregister(id);
  }
}

}  // namespace cvml
