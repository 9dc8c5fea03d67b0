// The delivery files agree with each other: the Dockerfile installs through
// the README's set-up script on Debian 12, runs the tests at build time and
// serves as a non-root user; CI runs the README's test command. Each check
// is also shown to catch the mistake it is for, on altered copies.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include "tests/delivery/delivery_checks.h"

namespace isocast::delivery {
namespace {

namespace fs = std::filesystem;

std::string read_source(const std::string& relative) {
  const fs::path p = fs::path(ISOCAST_SOURCE_DIR) / relative;
  std::ifstream in(p, std::ios::binary);
  EXPECT_TRUE(in) << "cannot read " << p;
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// Replaces the first `from` in `text` by `to` (the test fails if absent).
std::string altered(std::string text, const std::string& from, const std::string& to) {
  const auto at = text.find(from);
  EXPECT_NE(at, std::string::npos) << "\"" << from << "\" is not in the file";
  if (at != std::string::npos) text.replace(at, from.size(), to);
  return text;
}

class Delivery : public ::testing::Test {
 protected:
  std::string dockerfile = read_source("Dockerfile");
  std::string readme = read_source("README.md");
  std::string setup = read_source("scripts/setup.sh");
  std::string ci = read_source(".ci/run");
  std::vector<Instruction> docker = parse_dockerfile(dockerfile);
  std::string build_dir = build_dir_of_setup(setup);
};

TEST_F(Delivery, ParsesTheDockerfile) {
  ASSERT_FALSE(docker.empty());
  EXPECT_EQ(docker.front().keyword, "FROM");
  EXPECT_EQ(build_dir, "build");
  // Continuations are joined, comments dropped, keywords upper-cased.
  const auto d = parse_dockerfile("# c\nfrom debian:12\nrun a && \\\n  # inside\n  b\nCMD [\"x\", \"y z\"]\n");
  ASSERT_EQ(d.size(), 3u);
  EXPECT_EQ(d[0].keyword, "FROM");
  EXPECT_EQ(d[1].args, "a && b");
  EXPECT_EQ(command_words(d[2].args), (std::vector<std::string>{"x", "y z"}));
}

TEST_F(Delivery, BaseIsDebian12) {
  EXPECT_EQ(check_debian12_base(docker), "");
  EXPECT_NE(check_debian12_base(parse_dockerfile(altered(dockerfile, "FROM debian:12", "FROM debian:11"))), "");
  EXPECT_NE(check_debian12_base(parse_dockerfile(altered(dockerfile, "FROM debian:12", "FROM ubuntu:22.04"))), "");
  EXPECT_EQ(check_debian12_base(parse_dockerfile("FROM debian:bookworm-slim\n")), "");
  EXPECT_EQ(check_debian12_base(parse_dockerfile("FROM debian:12.5\n")), "");
}

TEST_F(Delivery, DockerfileAndReadmeUseTheSameSetupScript) {
  EXPECT_EQ(check_same_setup(docker, readme), "");
  EXPECT_EQ(setup_scripts_named(readme), std::set<std::string>{"scripts/setup.sh"});
  // The README's two commands go through it too, as it says.
  for (const char* script : {"scripts/run.sh", "scripts/test.sh"}) {
    EXPECT_NE(readme.find("bash " + std::string(script)), std::string::npos) << script;
    EXPECT_NE(read_source(script).find("bash scripts/setup.sh"), std::string::npos) << script;
  }
  EXPECT_NE(check_same_setup(parse_dockerfile(altered(dockerfile, "scripts/setup.sh", "scripts/docker-setup.sh")), readme), "");
  EXPECT_NE(check_same_setup(parse_dockerfile(altered(dockerfile, "bash scripts/setup.sh", "apt-get install -y cmake")), readme), "");
}

TEST_F(Delivery, DockerfileRunsTheTestsAtBuildTime) {
  EXPECT_EQ(check_tests_at_build(docker, build_dir), "");
  EXPECT_NE(check_tests_at_build(parse_dockerfile(altered(dockerfile, "ctest --test-dir build", "true")), build_dir), "");
  EXPECT_NE(check_tests_at_build(parse_dockerfile(altered(dockerfile, "--test-dir build", "--test-dir elsewhere")), build_dir), "");
}

TEST_F(Delivery, ContainerServesAsANonRootUser) {
  EXPECT_EQ(check_serves_as_non_root(docker, build_dir), "");
  const int user = [&] {
    for (int i = static_cast<int>(docker.size()) - 1; i >= 0; --i)
      if (docker[i].keyword == "USER") return i;
    return -1;
  }();
  ASSERT_GE(user, 0);
  const std::string line = "USER " + docker[user].args;
  EXPECT_NE(check_serves_as_non_root(parse_dockerfile(altered(dockerfile, line, "USER root")), build_dir), "");
  EXPECT_NE(check_serves_as_non_root(parse_dockerfile(altered(dockerfile, line + "\n", "")), build_dir), "");
  EXPECT_NE(check_serves_as_non_root(parse_dockerfile(altered(dockerfile, "\"serve\"", "\"render\"")), build_dir), "");
}

TEST_F(Delivery, CiRunsTheReadmesTestCommand) {
  const std::string command = readme_test_command(readme);
  EXPECT_EQ(command, "bash scripts/test.sh");
  EXPECT_EQ(check_ci_runs(ci, command), "");
  EXPECT_NE(check_ci_runs(altered(ci, command, "bash scripts/test.sh --quick"), command), "");
  EXPECT_NE(check_ci_runs("# " + command + "\n", command), "");
}

}  // namespace
}  // namespace isocast::delivery
