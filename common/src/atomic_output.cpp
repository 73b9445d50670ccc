#include "cvml/common/atomic_output.hpp"

#include <fcntl.h>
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

std::string errnoText() {
  return std::strerror(errno);
}

void fsyncPath(const fs::path& path, bool directory) {
  const int fd = ::open(path.c_str(), directory ? (O_RDONLY | O_DIRECTORY) : O_RDONLY);
  if (fd < 0) return;  // best effort for folders on file systems that refuse O_DIRECTORY
  ::fsync(fd);
  ::close(fd);
}

fs::path parentOf(const fs::path& target) {
  fs::path parent = target.parent_path();
  return parent.empty() ? fs::path(".") : parent;
}

}  // namespace

fs::path detail::hiddenSibling(const fs::path& target, std::string_view tag, std::string_view suffix) {
  static std::atomic<unsigned> counter{0};
  return parentOf(target) / ("." + target.filename().string() + ".cvml-" + std::string(tag) + "-" +
                             temporaries::processTag() + "-" + std::to_string(counter++) + std::string(suffix));
}

void checkOutputPath(const fs::path& target, bool overwrite, std::string_view component) {
  std::error_code ec;
  const auto status = fs::status(target, ec);
  if (fs::exists(status)) {
    if (fs::is_directory(status)) throw Error(component, "output " + target.string() + ": is a folder");
    if (!fs::is_regular_file(status))
      throw Error(component, "output " + target.string() +
                                 ": is not a regular file (a device, FIFO or socket); refusing to replace it");
    if (!overwrite)
      throw Error(component, "output " + target.string() + ": already exists (use --overwrite to replace it)");
  }
  const fs::path parent = parentOf(target);
  if (!fs::is_directory(parent, ec))
    throw Error(component, "output " + target.string() + ": folder " + parent.string() +
                               (fs::exists(parent, ec) ? " is not a folder" : " does not exist"));
  if (::access(parent.c_str(), W_OK | X_OK) != 0)
    throw Error(component, "output " + target.string() + ": folder " + parent.string() + " is not writable");
}

AtomicOutput::AtomicOutput(fs::path target, bool overwrite, std::string component)
    : t_{std::move(target), {}, std::move(component), overwrite} {
  checkOutputPath(t_.target, t_.overwrite, t_.component);
  temporaries::removeStale(t_.target);
  t_.temp = detail::hiddenSibling(t_.target, "tmp", t_.target.extension().string());
  t_.registration = temporaries::registerPath(t_.temp, false);
}

AtomicOutput::~AtomicOutput() {
  if (!t_.committed) abandon();
  temporaries::unregister(t_.registration);
}

void AtomicOutput::abandon() noexcept {
  std::error_code ec;
  fs::remove(t_.temp, ec);
  temporaries::unregister(t_.registration);
  t_.registration = -1;
}

void AtomicOutput::commit() {
  if (t_.committed) return;
  std::error_code ec;
  if (!fs::is_regular_file(t_.temp, ec))
    throw Error(t_.component, "output " + t_.target.string() + ": nothing was written");
  // Re-check: the target may have appeared while we worked.
  if (!t_.overwrite && fs::exists(t_.target, ec))
    throw Error(t_.component,
                "output " + t_.target.string() + ": appeared while writing (use --overwrite to replace it)");
  fsyncPath(t_.temp, false);
  if (::rename(t_.temp.c_str(), t_.target.c_str()) != 0)
    throw Error(t_.component, "output " + t_.target.string() + ": cannot rename temporary: " + errnoText());
  t_.committed = true;
  temporaries::unregister(t_.registration);
  t_.registration = -1;
  fsyncPath(parentOf(t_.target), true);
}

AtomicFile::AtomicFile(fs::path target, bool overwrite, std::string component)
    : out_(std::move(target), overwrite, component), component_(std::move(component)) {
  file_ = std::fopen(out_.tempPath().c_str(), "wb");
  if (!file_) throw Error(component_, "output " + out_.target().string() + ": cannot create: " + errnoText());
}

AtomicFile::~AtomicFile() {
  if (file_) std::fclose(file_);
}

void AtomicFile::write(const void* data, std::size_t size) {
  if (!file_) throw Error(component_, "output " + out_.target().string() + ": already closed");
  if (size && std::fwrite(data, 1, size, file_) != size)
    throw Error(component_, "output " + out_.target().string() + ": write failed: " + errnoText());
}

void AtomicFile::commit() {
  if (!file_) return;
  const bool ok = std::fflush(file_) == 0 && ::fsync(::fileno(file_)) == 0;
  const std::string why = ok ? "" : errnoText();
  const bool closed = std::fclose(file_) == 0;
  file_ = nullptr;
  if (!ok || !closed)
    throw Error(component_,
                "output " + out_.target().string() + ": write failed: " + (why.empty() ? errnoText() : why));
  out_.commit();
}

void writeFileAtomic(const fs::path& target, std::string_view content, bool overwrite, std::string_view component) {
  AtomicFile file(target, overwrite, std::string(component));
  file.write(content);
  file.commit();
}

}  // namespace cvml
