#pragma once
// The temporaries of atomic outputs (atomic_output.hpp, atomic_dir.hpp), and what happens to them
// when a tool dies.
//
// Names: ".<target name>.cvml-<tag>-<pid>-<start>-<n>[<ext>]" beside the target, tag "tmp" (being
// written) or "old" (a replaced folder being removed), pid and start the writing process's id and
// start time (clock ticks since boot, /proc/<pid>/stat field 22: a pid reused by another process
// has another start time), n a per-process counter.
// - SIGINT / SIGTERM: installSignalCleanup() (every tool, through tools::runTool) removes the live
//   temporaries from the signal handler with async-signal-safe calls only, then the process dies
//   by the signal as it would have.
// - SIGKILL leaves them: the next atomic output to the same target removes the stale temporaries of
//   processes that no longer run (removeStale) and says so in a warning.

#include <filesystem>
#include <string>
#include <string_view>
#include <vector>

namespace cvml::temporaries {

// "<pid>-<start>" of the calling process, read afresh on each call: a child forked after the parent
// asked (the loader's workers, a writer a test forks) has its own tag, not its parent's -- with a
// cached tag a SIGKILLed child's temporaries passed for a live process's and were never removed.
std::string processTag();

// Registers a live temporary (a file, or a folder removed with everything in it) for removal on
// SIGINT/SIGTERM; unregister() when it is committed or removed. At most 256 at once (more are
// still removed by their owners' destructors, just not from a signal).
int registerPath(const std::filesystem::path& path, bool folder);
void unregister(int id) noexcept;

// Installs the SIGINT/SIGTERM handler (idempotent). A tool that needs its own handler for a while
// (cvml-train's checkpoint on Ctrl-C) installs it over this one and restores it afterwards.
void installSignalCleanup();

// Removes the temporaries of `target` left by processes that are no longer running; returns them
// (each also logged as a warning naming the file and the dead process).
std::vector<std::filesystem::path> removeStale(const std::filesystem::path& target);

// Whether the process of a temporary's name ("<pid>-<start>", or the older "<pid>" alone) is alive.
bool ownerAlive(std::string_view pid_and_start);

}  // namespace cvml::temporaries
