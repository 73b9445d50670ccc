#include "cvml/common/atomic_dir.hpp"

#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <system_error>

#include "cvml/common/error.hpp"
#include "cvml/common/temporaries.hpp"

namespace fs = std::filesystem;

namespace cvml {

AtomicDirectory::AtomicDirectory(fs::path target, bool overwrite, std::string component, std::string marker)
    : t_{std::move(target), {}, std::move(component), overwrite} {
  while (!t_.target.empty() && t_.target.filename().empty()) t_.target = t_.target.parent_path();  // "out/"
  if (t_.target.empty()) throw Error(t_.component, "output folder name is empty");
  std::error_code ec;
  if (fs::exists(t_.target, ec)) {
    if (!fs::is_directory(t_.target, ec))
      throw Error(t_.component, "output " + t_.target.string() + ": exists and is not a folder");
    if (!t_.overwrite)
      throw Error(t_.component, "output " + t_.target.string() + ": already exists (use --overwrite to replace it)");
    if (!marker.empty() && !fs::exists(t_.target / marker, ec) && !fs::is_empty(t_.target, ec))
      throw Error(t_.component, "output " + t_.target.string() + ": exists and holds no " + marker +
                                    ", so it is not an output of this tool; refusing to replace it");
  }
  fs::path parent = t_.target.parent_path();
  if (parent.empty()) parent = ".";
  if (!fs::is_directory(parent, ec))
    throw Error(t_.component, "output " + t_.target.string() + ": folder " + parent.string() + " does not exist");
  if (::access(parent.c_str(), W_OK | X_OK) != 0)
    throw Error(t_.component, "output " + t_.target.string() + ": folder " + parent.string() + " is not writable");
  temporaries::removeStale(t_.target);
  t_.temp = detail::hiddenSibling(t_.target, "tmp");
  fs::create_directory(t_.temp, ec);
  if (ec)
    throw Error(t_.component,
                "output " + t_.target.string() + ": cannot create " + t_.temp.string() + ": " + ec.message());
  t_.registration = temporaries::registerPath(t_.temp, true);
}

AtomicDirectory::~AtomicDirectory() {
  if (!t_.committed) {
    std::error_code ec;
    fs::remove_all(t_.temp, ec);
  }
  temporaries::unregister(t_.registration);
}

void AtomicDirectory::commit() {
  if (t_.committed) return;
  std::error_code ec;
  fs::path old;
  if (fs::exists(t_.target, ec)) {
    if (!t_.overwrite)
      throw Error(t_.component,
                  "output " + t_.target.string() + ": appeared while writing (use --overwrite to replace it)");
    old = detail::hiddenSibling(t_.target, "old");
    fs::rename(t_.target, old, ec);
    if (ec)
      throw Error(t_.component, "output " + t_.target.string() + ": cannot move the old folder aside: " + ec.message());
  }
  fs::rename(t_.temp, t_.target, ec);
  if (ec) {
    if (!old.empty()) fs::rename(old, t_.target, ec);
    throw Error(t_.component, "output " + t_.target.string() + ": cannot rename the new folder into place");
  }
  t_.committed = true;
  temporaries::unregister(t_.registration);
  t_.registration = -1;
  if (!old.empty()) {
    const int id = temporaries::registerPath(old, true);
    fs::remove_all(old, ec);
    temporaries::unregister(id);
  }
}

}  // namespace cvml
