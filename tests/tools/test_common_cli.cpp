// What every cvml-* tool shares through tools/support (cvml/tools/cli.hpp).
#include <catch2/catch.hpp>
#include <string>
#include <vector>

#include "cvml/common/version.hpp"
#include "test_support.hpp"

TEST_CASE("every tool prints its name and the build's version with --version and exits 0", "[cli]") {
  std::vector<std::string> tools = {"cvml-synth", "cvml-stitch", "cvml-sample", "cvml-split"};
#ifdef CVML_TEST_TRAIN_TOOLS
  tools.insert(tools.end(), {"cvml-train", "cvml-eval"});
#endif
  for (const std::string& t : tools) {
    INFO(t);
    const auto r = cvml::test::runCommand((cvml::test::toolsDir() / t).string() + " --version");
    CHECK(r.exit_code == 0);
    CHECK(r.out == t + " " + cvml::kVersion + "\n");
    CHECK(r.err.empty());
  }
}
