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
    : target_(std::move(target)), component_(std::move(component)), overwrite_(overwrite) {
  checkOutputPath(target_, overwrite_, component_);
  temporaries::removeStale(target_);
  static std::atomic<unsigned> counter{0};
  const std::string name = "." + target_.filename().string() + ".cvml-tmp-" + temporaries::processTag() + "-" +
                           std::to_string(counter++) + target_.extension().string();
  temp_ = parentOf(target_) / name;
  registration_ = temporaries::registerPath(temp_, false);
}

AtomicOutput::~AtomicOutput() {
  if (!committed_) abandon();
  temporaries::unregister(registration_);
}

void AtomicOutput::abandon() noexcept {
  std::error_code ec;
  fs::remove(temp_, ec);
  temporaries::unregister(registration_);
  registration_ = -1;
}

void AtomicOutput::commit() {
  if (committed_) return;
  std::error_code ec;
  if (!fs::is_regular_file(temp_, ec)) throw Error(component_, "output " + target_.string() + ": nothing was written");
  // Re-check: the target may have appeared while we worked.
  if (!overwrite_ && fs::exists(target_, ec))
    throw Error(component_, "output " + target_.string() + ": appeared while writing (use --overwrite to replace it)");
  fsyncPath(temp_, false);
  if (::rename(temp_.c_str(), target_.c_str()) != 0)
    throw Error(component_, "output " + target_.string() + ": cannot rename temporary: " + errnoText());
  committed_ = true;
  temporaries::unregister(registration_);
  registration_ = -1;
  fsyncPath(parentOf(target_), true);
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
