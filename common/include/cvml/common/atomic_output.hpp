#pragma once
// Atomic output: every file a tool writes appears at its name complete or not at all.
//
// The data is written to a temporary file beside the target (same folder, so the final rename is
// atomic on POSIX file systems), flushed and fsync'ed, then renamed over the target, and the
// folder is fsync'ed. If anything fails before commit() -- an exception, an early return -- the
// destructor removes the temporary file, and so does SIGINT/SIGTERM (temporaries.hpp). A process
// killed with SIGKILL can leave a hidden temporary (".<name>.cvml-tmp-<pid>-<start>-<n><ext>"),
// never a partial file under the target's name; the next output to that name removes it.

#include <cstddef>
#include <cstdio>
#include <filesystem>
#include <string>
#include <string_view>

namespace cvml {

namespace detail {
// What AtomicOutput and AtomicDirectory (atomic_dir.hpp) hold: the target, the hidden temporary
// beside it, and the state of the swap.
struct AtomicTarget {
  std::filesystem::path target;
  std::filesystem::path temp;
  std::string component;  // of the errors
  bool overwrite = false;
  bool committed = false;
  int registration = -1;  // temporaries::registerPath of `temp` while it is not committed
};
// A fresh hidden name beside `target`: ".<name>.cvml-<tag>-<process tag>-<n><suffix>" (tag "tmp"
// for a temporary, "old" for a replaced folder; temporaries.hpp knows the pattern).
std::filesystem::path hiddenSibling(const std::filesystem::path& target, std::string_view tag,
                                    std::string_view suffix = "");
}  // namespace detail

// Fails (cvml::Error from `component`) unless `target` may be written: it must not exist unless
// `overwrite`, must be a regular file if it exists (never a folder, device, FIFO or socket), and
// its parent folder must exist and be writable. Call this
// before doing any long work so a bad -o fails at once.
void checkOutputPath(const std::filesystem::path& target, bool overwrite, std::string_view component);

// A temporary path beside `target` for a writer that is not ours (GDAL, OpenCV, OIIO): write
// the whole file at tempPath(), then commit(). The temporary keeps the target's extension, so
// libraries that pick a format from it still work.
class AtomicOutput {
 public:
  AtomicOutput(std::filesystem::path target, bool overwrite, std::string component);
  AtomicOutput(const AtomicOutput&) = delete;
  AtomicOutput& operator=(const AtomicOutput&) = delete;
  ~AtomicOutput();

  const std::filesystem::path& target() const { return t_.target; }
  const std::filesystem::path& tempPath() const { return t_.temp; }
  bool committed() const { return t_.committed; }

  // fsync the temporary, rename it to the target, fsync the folder.
  void commit();
  // Drop the temporary now (also done by the destructor when not committed).
  void abandon() noexcept;

 private:
  detail::AtomicTarget t_;
};

// A binary file written through stdio, atomically.
class AtomicFile {
 public:
  AtomicFile(std::filesystem::path target, bool overwrite, std::string component);
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;
  ~AtomicFile();

  void write(const void* data, std::size_t size);
  void write(std::string_view text) { write(text.data(), text.size()); }
  void commit();
  const std::filesystem::path& target() const { return out_.target(); }

 private:
  AtomicOutput out_;
  std::string component_;
  std::FILE* file_ = nullptr;
};

// Convenience: the whole content at once.
void writeFileAtomic(const std::filesystem::path& target, std::string_view content, bool overwrite,
                     std::string_view component);

}  // namespace cvml
