// Checks of the delivery files (Dockerfile, README, CI entry point, set-up
// scripts) on their text: no docker daemon needed. Each check returns ""
// when it holds, else what is wrong.
#pragma once

#include <set>
#include <string>
#include <vector>

namespace isocast::delivery {

// One Dockerfile instruction: keyword upper-cased, arguments with line
// continuations joined and comment lines dropped.
struct Instruction {
  std::string keyword, args;
};
std::vector<Instruction> parse_dockerfile(const std::string& text);

// The words of an exec-form JSON array (["a", "b"]) or of a shell-form line.
std::vector<std::string> command_words(const std::string& args);

// The set-up scripts (scripts/...setup....sh) named anywhere in `text`.
std::set<std::string> setup_scripts_named(const std::string& text);

// The build folder a set-up script configures ("cmake -S . -B DIR").
std::string build_dir_of_setup(const std::string& setup_sh);

// The README's test command: the first indented command line after the
// paragraph that starts "Test it".
std::string readme_test_command(const std::string& readme);

// FROM is Debian 12 (debian:12..., debian:bookworm...).
std::string check_debian12_base(const std::vector<Instruction>& docker);
// The Dockerfile runs exactly the set-up scripts the README names.
std::string check_same_setup(const std::vector<Instruction>& docker, const std::string& readme);
// A RUN after the set-up runs the tests (ctest on the set-up's build
// folder, or scripts/test.sh).
std::string check_tests_at_build(const std::vector<Instruction>& docker, const std::string& build_dir);
// The last USER is not root, is created by an earlier RUN, and the image
// starts `isocast serve` (ENTRYPOINT + CMD) from WORKDIR/build_dir/cli.
std::string check_serves_as_non_root(const std::vector<Instruction>& docker, const std::string& build_dir);
// `run` (the CI entry point) has a command line equal to `command`.
std::string check_ci_runs(const std::string& run, const std::string& command);

}  // namespace isocast::delivery
