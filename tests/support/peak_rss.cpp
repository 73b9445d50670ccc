// cvml-test-peak-rss OUT COMMAND [ARGS...]: runs COMMAND (stdin/stdout/stderr inherited), writes
// its peak resident set size in KiB (wait4's ru_maxrss) to OUT and exits with its status.
//
// Why a helper: Linux's ru_maxrss of a process includes what it held before exec, and a child
// forked from a test process starts as a copy of it -- after a few hundred MB of test fixtures, a
// tool forked directly would report them as its own. Forked from this small program, the tool's
// figure is its own (plus this program's ~1-2 MB).
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: cvml-test-peak-rss OUT COMMAND [ARGS...]\n");
    return 2;
  }
  const pid_t pid = fork();
  if (pid < 0) return 127;
  if (pid == 0) {
    execv(argv[2], argv + 2);
    _exit(127);
  }
  int status = 0;
  rusage ru{};
  if (wait4(pid, &status, 0, &ru) < 0) return 127;
  if (FILE* f = std::fopen(argv[1], "w")) {
    std::fprintf(f, "%ld\n", ru.ru_maxrss);
    std::fclose(f);
  }
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}
