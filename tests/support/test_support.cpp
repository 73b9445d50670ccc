#include "test_support.hpp"

#include <sys/wait.h>

#include <atomic>
#include <cstdio>
#include <fstream>
#include <sstream>

namespace cvml::test {

CommandResult runCommand(const std::string& command_line) {
  static std::atomic<unsigned> counter{0};
  const std::string tag = std::to_string(counter++);
  const std::string out_file = ".cmd-out-" + tag, err_file = ".cmd-err-" + tag;
  const std::string full = "(" + command_line + ") >" + out_file + " 2>" + err_file + " </dev/null";
  const int status = std::system(full.c_str());
  CommandResult r;
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  auto slurp = [](const std::string& f) {
    std::ifstream in(f);
    std::stringstream ss;
    ss << in.rdbuf();
    std::remove(f.c_str());
    return ss.str();
  };
  r.out = slurp(out_file);
  r.err = slurp(err_file);
  return r;
}

}  // namespace cvml::test
