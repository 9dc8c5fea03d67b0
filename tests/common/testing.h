// Shared helpers for the test suite.
#pragma once

#include <filesystem>
#include <string>

namespace isocast::testing {

// A path under ../shared/data/real (override with $ISOCAST_REAL_DATA).
// Tests that need it call GTEST_SKIP when the folder is absent.
std::filesystem::path real_data(const std::string& relative = "");
bool have_real_data();

// A fresh, empty scratch folder for this test (under the build tree),
// removed at the start of the next run with the same name.
std::filesystem::path scratch_dir(const std::string& name);

// The built isocast executable (for CLI tests).
std::filesystem::path isocast_exe();

// Runs a shell command, returns its exit status and captures stdout+stderr.
int run(const std::string& command, std::string* output = nullptr);

}  // namespace isocast::testing
